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
//!
//! Layout jitter (`[scenario] layout_jitter_m / layout_jitter_deg`, see
//! [`LayoutJitter`]): each discrete object (building, wall, tree, parked car, pole,
//! sign) is drawn exactly as without jitter and then moved rigidly by its own
//! [`Placement`], drawn from a separate fork of the scene stream. So the other draws
//! (scatterer jitter, RCS, phase, clutter) are the same with or without it, and with
//! both bounds 0 no placement is drawn and the scene is bit for bit the fixed layout.

use super::scenario::{LayoutJitter, MoverKind, MoverSpec, Scenario};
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

/// The rigid motion the layout jitter gives one object: a rotation by `rotation_rad`
/// about `centre_m`, then a translation by `offset_m`.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Placement {
    /// The object's reference point as the scenario gives it (m).
    pub centre_m: [f64; 2],
    /// Translation of the reference point (m).
    pub offset_m: [f64; 2],
    /// Rotation about the reference point (rad, CCW).
    pub rotation_rad: f64,
    /// No motion at all: [`Placement::apply`] returns its input unchanged (bitwise).
    identity: bool,
}

impl Placement {
    /// No motion (the object stays where the scenario puts it).
    pub fn identity(centre_m: [f64; 2]) -> Self {
        Self { centre_m, offset_m: [0.0, 0.0], rotation_rad: 0.0, identity: true }
    }

    /// The placement of an object of reference point `centre_m` under `jitter`: offset
    /// uniform in the disc of radius `max_offset_m`, rotation uniform in
    /// ±`max_rotation_deg`. Always three draws, whichever bound is 0, so that the
    /// objects' draws do not depend on each other's bounds. No draw at all (identity)
    /// when both bounds are 0.
    pub fn draw(jitter: &LayoutJitter, centre_m: [f64; 2], rng: &mut Rng) -> Self {
        if jitter.is_none() {
            return Self::identity(centre_m);
        }
        let r = jitter.max_offset_m * rng.uniform().sqrt();
        let a = rng.uniform() * TAU;
        let rot = jitter.max_rotation_deg.to_radians() * (2.0 * rng.uniform() - 1.0);
        Self { centre_m, offset_m: [r * a.cos(), r * a.sin()], rotation_rad: rot, identity: false }
    }

    /// A point of the object moved with it.
    pub fn apply(&self, x_m: f64, y_m: f64) -> (f64, f64) {
        if self.identity {
            return (x_m, y_m);
        }
        let (s, c) = self.rotation_rad.sin_cos();
        let (ux, uy) = (x_m - self.centre_m[0], y_m - self.centre_m[1]);
        (
            self.centre_m[0] + (c * ux - s * uy) + self.offset_m[0],
            self.centre_m[1] + (s * ux + c * uy) + self.offset_m[1],
        )
    }
}

/// What a [`SceneObject`] is.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum ObjectKind {
    /// A building outline or an open wall (`[[buildings]]`, `[[walls]]`).
    Wall,
    Tree,
    Car,
    /// A pole or a road sign (one point reflector).
    Point,
}

/// One discrete object of the scene and where the layout jitter put it.
#[derive(Debug, Clone, PartialEq)]
pub struct SceneObject {
    pub kind: ObjectKind,
    /// Its scatterers: indices into [`Scene::scatterers`].
    pub scatterers: std::ops::Range<usize>,
    /// Its occluding segments: indices into [`Scene::walls`] (empty but for walls).
    pub segments: std::ops::Range<usize>,
    /// The rigid motion applied to it (identity without layout jitter).
    pub placement: Placement,
}

/// The whole scene.
#[derive(Debug, Clone)]
pub struct Scene {
    /// Every static scatterer.
    pub scatterers: Scatterers,
    /// The discrete objects (not the clutter), in scenario order: walls and buildings,
    /// trees, cars, poles and signs.
    pub objects: Vec<SceneObject>,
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
    /// Draws the scene of `scenario` from `rng` (one fork per component: clutter 10,
    /// walls 11, trees 12, cars 13, points 14, movers 15, layout jitter 16 — forked
    /// again per object kind).
    pub fn new(scenario: &Scenario, rng: &Rng) -> Self {
        let mut sc = Scatterers::default();
        let mut walls = Vec::new();
        let mut objects = Vec::new();
        let jitter = &scenario.layout_jitter;
        let jr = rng.fork(16);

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
        let mut pr = jr.fork(0);
        for w in &scenario.walls {
            let n = w.points.len();
            let centre = mean_point(&w.points);
            let pl = Placement::draw(jitter, centre, &mut pr);
            let (sc0, seg0) = (sc.len(), walls.len());
            let n_seg = if w.closed { n } else { n - 1 };
            for k in 0..n_seg {
                let (a, b) = (w.points[k], w.points[(k + 1) % n]);
                if w.occludes {
                    let (a0, a1) = pl.apply(a[0], a[1]);
                    let (b0, b1) = pl.apply(b[0], b[1]);
                    walls.push([a0, a1, b0, b1]);
                }
                let len = (b[0] - a[0]).hypot(b[1] - a[1]);
                if len <= 0.0 {
                    continue;
                }
                let m = (len / w.spacing_m).ceil().max(1.0) as usize;
                let step = len / m as f64;
                let (ux, uy) = ((b[0] - a[0]) / len, (b[1] - a[1]) / len);
                let zmax = w.height_m.clamp(0.3, 5.0);
                for j in 0..m {
                    let along = (j as f64 + r.uniform()) * step;
                    let across = r.uniform_range(-0.03, 0.03);
                    let x = a[0] + ux * along - uy * across;
                    let y = a[1] + uy * along + ux * across;
                    let z = r.uniform_range(0.3, zmax.max(0.31));
                    let rcs = exponential(&mut r, w.rcs_per_m * step);
                    let (x, y) = pl.apply(x, y);
                    sc.push(x, y, z, rcs, r.uniform() * TAU);
                }
            }
            objects.push(SceneObject { kind: ObjectKind::Wall, scatterers: sc0..sc.len(), segments: seg0..walls.len(), placement: pl });
        }

        let mut r = rng.fork(12);
        let mut pr = jr.fork(1);
        for t in &scenario.trees {
            for p in &t.positions {
                let pl = Placement::draw(jitter, *p, &mut pr);
                let sc0 = sc.len();
                let mean = t.rcs_m2 / t.scatterers as f64;
                for _ in 0..t.scatterers {
                    let rad = t.radius_m * r.uniform().sqrt();
                    let ang = r.uniform() * TAU;
                    let z = r.uniform_range(2.0f64.min(t.height_m), t.height_m);
                    let rcs = exponential(&mut r, mean);
                    let (x, y) = pl.apply(p[0] + rad * ang.cos(), p[1] + rad * ang.sin());
                    sc.push(x, y, z, rcs, r.uniform() * TAU);
                }
                objects.push(SceneObject { kind: ObjectKind::Tree, scatterers: sc0..sc.len(), segments: 0..0, placement: pl });
            }
        }

        let mut r = rng.fork(13);
        let mut pr = jr.fork(2);
        for c in &scenario.cars {
            for p in &c.placements {
                let pl = Placement::draw(jitter, [p[0], p[1]], &mut pr);
                let sc0 = sc.len();
                let yaw = FRAC_PI_2 - p[2].to_radians();
                let (s, co) = yaw.sin_cos();
                for b in car_body(c.length_m, c.width_m, c.rcs_m2, &mut r) {
                    let (x, y) = pl.apply(p[0] + co * b.dx_m - s * b.dy_m, p[1] + s * b.dx_m + co * b.dy_m);
                    sc.push(x, y, b.z_m, b.rcs_m2, b.phase_rad);
                }
                objects.push(SceneObject { kind: ObjectKind::Car, scatterers: sc0..sc.len(), segments: 0..0, placement: pl });
            }
        }

        let mut r = rng.fork(14);
        let mut pr = jr.fork(3);
        for p in &scenario.points {
            for q in &p.positions {
                let pl = Placement::draw(jitter, *q, &mut pr);
                let sc0 = sc.len();
                let (x, y) = pl.apply(q[0], q[1]);
                sc.push(x, y, p.height_m, p.rcs_m2, r.uniform() * TAU);
                objects.push(SceneObject { kind: ObjectKind::Point, scatterers: sc0..sc.len(), segments: 0..0, placement: pl });
            }
        }

        let mut r = rng.fork(15);
        let movers = scenario.movers.iter().map(|m| Mover::new(m, &mut r)).collect();
        let index = CellIndex::new(&sc, CELL_M);
        Self { scatterers: sc, objects, walls, movers, index }
    }
}

/// The mean of a polyline's vertices (its reference point for the layout jitter).
fn mean_point(points: &[[f64; 2]]) -> [f64; 2] {
    let n = points.len().max(1) as f64;
    let (sx, sy) = points.iter().fold((0.0, 0.0), |(sx, sy), p| (sx + p[0], sy + p[1]));
    [sx / n, sy / n]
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

    /// FNV-1a over the bits of every static scatterer and occluding segment.
    fn scene_hash(sc: &Scene) -> u64 {
        let mut h: u64 = 0xcbf2_9ce4_8422_2325;
        let mut eat = |v: f64| h = (h ^ v.to_bits()).wrapping_mul(0x0100_0000_01b3);
        let p = &sc.scatterers;
        for i in 0..p.len() {
            for v in [p.x_m[i], p.y_m[i], p.z_m[i], p.rcs_m2[i], p.phase_rad[i]] {
                eat(v);
            }
        }
        for w in &sc.walls {
            for v in w {
                eat(*v);
            }
        }
        h
    }

    /// The park scenario with `extra` lines added to its `[scenario]` table.
    fn park_with(extra: &str) -> Scenario {
        let text = super::super::scenario::BUILTIN[0].1;
        assert!(text.contains("[scenario]\n"));
        Scenario::from_toml_str(&text.replacen("[scenario]\n", &format!("[scenario]\n{extra}\n"), 1)).unwrap()
    }

    fn park_scene(extra: &str, seed: u64) -> Scene {
        Scene::new(&park_with(extra), &Rng::new(seed).fork(1))
    }

    #[test]
    fn zero_layout_jitter_is_the_fixed_layout_bit_for_bit() {
        // The hashes of the built-in scenes as drawn before the layout jitter existed
        // (main 9b167f6): the fixed layout must not change by a bit.
        let before = [
            ("park", 0, 40825, 0x8dc9_1a70_4f17_b241u64),
            ("park", 7, 40825, 0xd06a_421c_fb99_3e18),
            ("street", 0, 29903, 0x20ad_8bf6_df67_22d3),
            ("field", 7, 27155, 0x2445_7477_5d70_2f2a),
        ];
        for (name, seed, n, hash) in before {
            let sc = Scene::new(&Scenario::builtin(name).unwrap(), &Rng::new(seed).fork(1));
            assert_eq!((sc.scatterers.len(), scene_hash(&sc)), (n, hash), "{name} seed {seed}");
        }
        let plain = park_scene("", 3);
        let zero = park_scene("layout_jitter_m = 0.0\nlayout_jitter_deg = 0", 3);
        assert_eq!(scene_hash(&plain), scene_hash(&zero));
        assert_eq!(plain.walls, zero.walls);
        assert_eq!(plain.objects, zero.objects);
        assert!(zero.objects.iter().all(|o| o.placement == Placement::identity(o.placement.centre_m)));
    }

    #[test]
    fn layout_jitter_moves_each_object_rigidly_and_leaves_every_other_draw() {
        let (max_m, max_deg) = (1.5f64, 3.0f64);
        let fixed = park_scene("", 4);
        let moved = park_scene(&format!("layout_jitter_m = {max_m}\nlayout_jitter_deg = {max_deg}"), 4);
        // Same objects, same scatterers per object, same segments.
        // park: 7 buildings + 1 fence, 35 trees, 23 cars, 20 poles + 6 signs.
        assert_eq!(fixed.objects.len(), 92);
        assert_eq!(moved.objects.len(), fixed.objects.len());
        assert_eq!(moved.scatterers.len(), fixed.scatterers.len());
        assert_eq!(moved.walls.len(), fixed.walls.len());
        let (f, m) = (&fixed.scatterers, &moved.scatterers);
        // Heights, RCS and phases are untouched draws.
        for i in 0..f.len() {
            assert_eq!(
                [f.z_m[i], f.rcs_m2[i], f.phase_rad[i]].map(f64::to_bits),
                [m.z_m[i], m.rcs_m2[i], m.phase_rad[i]].map(f64::to_bits),
                "scatterer {i}"
            );
        }
        // The clutter (every scatterer before the first object) has not moved at all.
        let first = moved.objects[0].scatterers.start;
        assert!(first > 30000);
        assert!((0..first).all(|i| f.x_m[i].to_bits() == m.x_m[i].to_bits() && f.y_m[i].to_bits() == m.y_m[i].to_bits()));
        let mut max_offset = 0.0f64;
        for (fo, mo) in fixed.objects.iter().zip(&moved.objects) {
            assert_eq!((fo.kind, &fo.scatterers, &fo.segments), (mo.kind, &mo.scatterers, &mo.segments));
            let pl = mo.placement;
            assert_eq!(pl.centre_m, fo.placement.centre_m);
            let off = pl.offset_m[0].hypot(pl.offset_m[1]);
            assert!(off <= max_m && pl.rotation_rad.abs() <= max_deg.to_radians(), "{pl:?}");
            assert!(off > 0.0 && pl.rotation_rad != 0.0);
            max_offset = max_offset.max(off);
            // Rigid: each scatterer keeps its distance to the (moved) reference point and
            // turns by the object's rotation about it; so it moves by at most the offset
            // plus the chord of the rotation.
            let c = pl.centre_m;
            let c2 = [c[0] + pl.offset_m[0], c[1] + pl.offset_m[1]];
            for i in fo.scatterers.clone() {
                let (u, v) = ([f.x_m[i] - c[0], f.y_m[i] - c[1]], [m.x_m[i] - c2[0], m.y_m[i] - c2[1]]);
                let (ru, rv) = (u[0].hypot(u[1]), v[0].hypot(v[1]));
                assert!((ru - rv).abs() < 1e-9, "object {pl:?} scatterer {i}: {ru} vs {rv}");
                if ru > 0.5 {
                    let turn = wrap_angle(v[1].atan2(v[0]) - u[1].atan2(u[0]));
                    assert!((turn - pl.rotation_rad).abs() < 1e-9, "{turn} vs {}", pl.rotation_rad);
                }
                let moved_m = (m.x_m[i] - f.x_m[i]).hypot(m.y_m[i] - f.y_m[i]);
                assert!(moved_m <= off + 2.0 * (pl.rotation_rad / 2.0).sin().abs() * ru + 1e-9);
            }
            // The occluding segments move with the object's scatterers.
            for k in fo.segments.clone() {
                let (a, b) = (fixed.walls[k], moved.walls[k]);
                let (pa, pb) = (pl.apply(a[0], a[1]), pl.apply(a[2], a[3]));
                assert!((pa.0 - b[0]).abs() < 1e-9 && (pa.1 - b[1]).abs() < 1e-9 && (pb.0 - b[2]).abs() < 1e-9 && (pb.1 - b[3]).abs() < 1e-9);
                assert!(((a[2] - a[0]).hypot(a[3] - a[1]) - (b[2] - b[0]).hypot(b[3] - b[1])).abs() < 1e-9);
            }
        }
        // The offsets fill the disc: E|d|² = R²/2 (std of the mean over 92 objects ≈ 0.07 m²).
        let ms: f64 = moved.objects.iter().map(|o| o.placement.offset_m[0].powi(2) + o.placement.offset_m[1].powi(2)).sum::<f64>() / 92.0;
        assert!((ms - max_m * max_m / 2.0).abs() < 0.3, "{ms}");
        assert!(max_offset > 0.9 * max_m, "{max_offset}");
    }

    #[test]
    fn layout_jitter_is_reproducible_per_seed_and_differs_between_seeds() {
        let key = "layout_jitter_m = 1.5\nlayout_jitter_deg = 2";
        let (a, b, c) = (park_scene(key, 5), park_scene(key, 5), park_scene(key, 6));
        assert_eq!(scene_hash(&a), scene_hash(&b));
        assert_eq!(a.objects, b.objects);
        for (oa, oc) in a.objects.iter().zip(&c.objects) {
            assert_ne!(oa.placement.offset_m, oc.placement.offset_m);
            assert_ne!(oa.placement.rotation_rad, oc.placement.rotation_rad);
        }
        // Offset only: no rotation drawn into the positions.
        let t = park_scene("layout_jitter_m = 1.0", 5);
        assert!(t.objects.iter().all(|o| o.placement.rotation_rad == 0.0 && o.placement.offset_m != [0.0, 0.0]));
        // Rotation only: reference points stay.
        let r = park_scene("layout_jitter_deg = 2", 5);
        assert!(r.objects.iter().all(|o| o.placement.offset_m == [0.0, 0.0] && o.placement.rotation_rad.abs() <= 2f64.to_radians()));
    }

    /// Smallest distance from the vehicle's true path (sampled every 0.1 s) to any
    /// object scatterer or occluding segment of the scene (m).
    fn path_clearance_m(scenario: &Scenario, scene: &Scene) -> f64 {
        let traj = super::super::trajectory::Trajectory::new(&scenario.trajectory).unwrap();
        let n = (traj.duration_s() / 0.1).ceil() as usize;
        let path: Vec<(f64, f64)> = (0..=n).map(|k| {
            let p = traj.state(k as f64 * 0.1).pose;
            (p.x_m, p.y_m)
        }).collect();
        let first = scene.objects.first().map_or(scene.scatterers.len(), |o| o.scatterers.start);
        let sc = &scene.scatterers;
        let mut best = f64::INFINITY;
        for i in first..sc.len() {
            for &(x, y) in &path {
                best = best.min((sc.x_m[i] - x).hypot(sc.y_m[i] - y));
            }
        }
        for w in &scene.walls {
            for &(x, y) in &path {
                best = best.min(point_segment_distance(x, y, w));
            }
        }
        best
    }

    #[test]
    fn park_layout_jitter_keeps_objects_off_the_vehicle_path() {
        // The fixed park keeps 3 m between the loop road's centre line and the nearest
        // object (the sign at (318, 150)); a 1.5 m jitter (+ 2° turns) may take at most
        // 1.5 m of it (signs are points), so every object stays ≥ 1.5 m from the path,
        // beyond the vehicle's half width. Checked over the 16 seeds of the Monte-Carlo
        // run (scripts/layout_jitter_mc.py): 1.90 m at the worst of seeds 0-7.
        let fixed = park_with("");
        let c0 = path_clearance_m(&fixed, &Scene::new(&fixed, &Rng::new(0).fork(1)));
        assert!((2.9..3.1).contains(&c0), "{c0}");
        let jittered = park_with("layout_jitter_m = 1.5\nlayout_jitter_deg = 2");
        for seed in 0..16 {
            let c = path_clearance_m(&jittered, &Scene::new(&jittered, &Rng::new(seed).fork(1)));
            assert!(c >= 1.5, "seed {seed}: an object {c:.2} m from the path");
        }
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
