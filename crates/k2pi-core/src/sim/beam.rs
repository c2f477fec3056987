//! What one azimuth sees: the scatterers inside the beam and the range gate, not
//! hidden by a wall, each turned into an [`Echo`] (amplitude, range, radial velocity).
//!
//! - Antenna pattern (stated, the spec leaves it open): Gaussian main lobe, no side
//!   lobes. One-way power gain G(δ)/G = exp(−4·ln2·(δ/θ3)²) in azimuth (θ3 =
//!   `beamwidth_3db_deg`), so the two-way voltage factor of the spec is
//!   g(δ)² = exp(−4·ln2·(δ/θ3)²) (−6 dB two-way at δ = ±θ3/2). The lobe is cut at
//!   |δ| ≤ 1.5·θ3 (two-way power −54 dB). In elevation, a fan beam pointing at the horizon
//!   with a Gaussian pattern in the sine of the elevation ε, exp(−ln2·(sin ε/sin(θel/2))²)
//!   two-way voltage (3 dB one-way at ε = ±θel/2), θel = 30000/(G·θ3) degrees (the
//!   gain–beamwidth rule of thumb: ≈ 60° for 20 dB and 5°), clamped to [5°, 120°].
//! - Radar equation: received power P = Pt·G²·λ²·σ/((4π)³·R⁴) with R the slant range
//!   from the antenna (mount height) to the scatterer; amplitude A = g²·√P·(LSB/√W).
//! - Range gate: scatterers with slant range < 0.5 m or horizontal range > 1.1·range_max_m
//!   are not synthesised (the front end's band-pass rejects them; the sharp far cut is
//!   a simplification).
//! - Occlusion: a polar buffer of the nearest occluding wall along rays every 0.25°
//!   across the beam; a scatterer is visible if it is no further than that wall (+0.5 m,
//!   so that the wall's own scatterers are seen). Only walls occlude (not cars or trees).
//! - Radial velocity: of the scatterer relative to the moving antenna, v_r =
//!   (v_scatterer − v_radar)·u with u the unit vector from the antenna to the scatterer.

use super::beat::Echo;
use super::scene::{CellIndex, Segment};
use crate::config::RadarConfig;
use crate::physics::{dbm_to_w, db_to_linear};

/// Angular spacing of the occlusion rays (rad).
const RAY_STEP_RAD: f64 = 0.25 * std::f64::consts::PI / 180.0;
/// Slack behind an occluder within which scatterers stay visible (m).
const OCCLUSION_SLACK_M: f64 = 0.5;
/// Nearest slant range synthesised (m).
const NEAR_CUT_M: f64 = 0.5;
/// Far horizontal cut, as a multiple of `range_max_m`.
pub const FAR_CUT_FACTOR: f64 = 1.1;

/// The antenna at one azimuth: position (world, m), beam direction (world yaw, rad)
/// and velocity (world, m/s).
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Antenna {
    pub x_m: f64,
    pub y_m: f64,
    pub z_m: f64,
    pub beam_yaw_rad: f64,
    pub vx_mps: f64,
    pub vy_mps: f64,
}

/// A scatterer with its own velocity (moving objects).
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct MovingPoint {
    pub x_m: f64,
    pub y_m: f64,
    pub z_m: f64,
    pub rcs_m2: f64,
    pub phase_rad: f64,
    pub vx_mps: f64,
    pub vy_mps: f64,
}

/// Beam geometry and radar-equation constants, plus the occlusion scratch buffer.
#[derive(Debug, Clone)]
pub struct Beam {
    k_az: f64,
    k_el: f64,
    cut_rad: f64,
    tan_cut: f64,
    far_m: f64,
    /// √(Pt·G²·λ²/(4π)³)·LSB/√W: amplitude of σ = 1 m² at R = 1 m (LSB).
    amp_1m: f64,
    occl: Vec<f64>,
}

impl Beam {
    /// Plans the beam for `config`; `lsb_per_sqrt_w` comes from the receiver gain staging.
    pub fn new(config: &RadarConfig, lsb_per_sqrt_w: f64) -> Self {
        let th3 = config.beamwidth_3db_rad();
        let g = db_to_linear(config.antenna_gain_db);
        let th_el_deg = (30000.0 / (g * config.beamwidth_3db_deg)).clamp(5.0, 120.0);
        let th_el = th_el_deg.to_radians();
        let cut = 1.5 * th3;
        let lam = config.wavelength_m();
        let k_radar = dbm_to_w(config.transmit_power_dbm) * g * g * lam * lam
            / (4.0 * std::f64::consts::PI).powi(3);
        let rays = (2.0 * cut / RAY_STEP_RAD).ceil() as usize + 1;
        Self {
            k_az: 4.0 * std::f64::consts::LN_2 / (th3 * th3),
            k_el: std::f64::consts::LN_2 / (th_el / 2.0).sin().powi(2),
            cut_rad: cut,
            tan_cut: cut.tan(),
            far_m: FAR_CUT_FACTOR * config.range_max_m,
            amp_1m: k_radar.sqrt() * lsb_per_sqrt_w,
            occl: vec![f64::INFINITY; rays],
        }
    }

    /// Horizontal distance beyond which nothing is synthesised (m).
    pub fn far_m(&self) -> f64 {
        self.far_m
    }

    /// Half-width of the synthesised lobe (rad).
    pub fn cut_rad(&self) -> f64 {
        self.cut_rad
    }

    /// Two-way voltage pattern g² at azimuth offset `d_az` (rad) and elevation `el` (rad).
    pub fn pattern(&self, d_az_rad: f64, el_rad: f64) -> f64 {
        self.pattern_sine(d_az_rad, el_rad.sin())
    }

    /// The same with the elevation given by its sine (the elevation lobe is Gaussian in
    /// sin ε, 3 dB one-way at sin ε = ±sin(θel/2)).
    #[inline]
    pub fn pattern_sine(&self, d_az_rad: f64, sin_el: f64) -> f64 {
        (-self.k_az * d_az_rad * d_az_rad - self.k_el * sin_el * sin_el).exp()
    }

    /// Amplitude before the front end (LSB) of an RCS `rcs_m2` at slant range `r_m`
    /// on the beam axis.
    pub fn amplitude_lsb(&self, rcs_m2: f64, r_m: f64) -> f64 {
        self.amp_1m * rcs_m2.sqrt() / (r_m * r_m)
    }

    /// Fills the occlusion buffer for an antenna from the candidate walls.
    fn occlusion(&mut self, ant: &Antenna, walls: &[Segment]) {
        self.occl.fill(f64::INFINITY);
        let (s, c) = ant.beam_yaw_rad.sin_cos();
        let n = self.occl.len();
        for w in walls {
            // Endpoints in the beam frame (u along the axis, v to the left).
            let (ax, ay) = (w[0] - ant.x_m, w[1] - ant.y_m);
            let (bx, by) = (w[2] - ant.x_m, w[3] - ant.y_m);
            let (au, av) = (ax * c + ay * s, -ax * s + ay * c);
            let (bu, bv) = (bx * c + by * s, -bx * s + by * c);
            if au <= 0.0 && bu <= 0.0 {
                continue;
            }
            // Angular interval of the segment; if it straddles the antenna, test all rays.
            let (j0, j1) = if au > 0.0 && bu > 0.0 {
                let (ta, tb) = (av.atan2(au), bv.atan2(bu));
                let (lo, hi) = if ta < tb { (ta, tb) } else { (tb, ta) };
                if hi < -self.cut_rad || lo > self.cut_rad {
                    continue;
                }
                let j0 = ((lo + self.cut_rad) / RAY_STEP_RAD).floor().max(0.0) as usize;
                let j1 = (((hi + self.cut_rad) / RAY_STEP_RAD).ceil() as usize).min(n - 1);
                (j0, j1)
            } else {
                (0, n - 1)
            };
            let (ex, ey) = (bu - au, bv - av);
            for j in j0..=j1 {
                let d = -self.cut_rad + j as f64 * RAY_STEP_RAD;
                let (rs, rc) = d.sin_cos();
                // Solve t·(rc, rs) = a + q·e, t > 0, q in [0, 1].
                let den = rc * ey - rs * ex;
                if den.abs() < 1e-12 {
                    continue;
                }
                let t = (au * ey - av * ex) / den;
                let q = (au * rs - av * rc) / den;
                if t > 0.0 && (0.0..=1.0).contains(&q) && t < self.occl[j] {
                    self.occl[j] = t;
                }
            }
        }
    }

    fn visible(&self, d_az: f64, dist_m: f64) -> bool {
        let f = (d_az + self.cut_rad) / RAY_STEP_RAD;
        let j = f.floor();
        if j < 0.0 {
            return true;
        }
        let j = j as usize;
        let n = self.occl.len();
        let lim = if j + 1 < n {
            // Interpolate between rays (∞ where a ray hits nothing).
            let (a, b) = (self.occl[j], self.occl[j + 1]);
            if a.is_finite() && b.is_finite() {
                let w = f - j as f64;
                a + w * (b - a)
            } else {
                a.min(b)
            }
        } else if j < n {
            self.occl[j]
        } else {
            return true;
        };
        dist_m <= lim + OCCLUSION_SLACK_M
    }

    /// Appends to `out` the echoes of the static scatterers of `index` and of the moving
    /// points seen by the antenna `ant`, with `walls` as occluders. Only the cells that
    /// overlap the beam's wedge are visited.
    pub fn gather(
        &mut self,
        ant: &Antenna,
        index: &CellIndex,
        movers: &[MovingPoint],
        walls: &[Segment],
        out: &mut Vec<Echo>,
    ) {
        self.occlusion(ant, walls);
        let (s, c) = ant.beam_yaw_rad.sin_cos();
        let far2 = self.far_m * self.far_m;
        // The wedge (apex at the antenna, half-angle cut, length far) lies inside the
        // triangle apex, far·(1, ±tan cut) in the beam frame: its bounding box.
        let (fx, fy) = (self.far_m * c, self.far_m * s);
        let (wx, wy) = (-self.far_m * self.tan_cut * s, self.far_m * self.tan_cut * c);
        let xs4 = [ant.x_m, ant.x_m + fx + wx, ant.x_m + fx - wx];
        let ys4 = [ant.y_m, ant.y_m + fy + wy, ant.y_m + fy - wy];
        let x_lo = xs4.iter().copied().fold(f64::INFINITY, f64::min);
        let x_hi = xs4.iter().copied().fold(f64::NEG_INFINITY, f64::max);
        let y_lo = ys4.iter().copied().fold(f64::INFINITY, f64::min);
        let y_hi = ys4.iter().copied().fold(f64::NEG_INFINITY, f64::max);
        // A cell can hold a point of the wedge only if its centre is within the cell's
        // half-diagonal of the wedge.
        let rc = index.cell_m() * std::f64::consts::FRAC_1_SQRT_2;
        let rc_side = rc / self.cut_rad.cos();
        let pts = &index.points;
        let (xs, ys, zs) = (&pts.x_m[..], &pts.y_m[..], &pts.z_m[..]);
        let (rcs, ph) = (&pts.rcs_m2[..], &pts.phase_rad[..]);
        let tan_cut = self.tan_cut;
        let far = self.far_m;
        index.for_cells_in_box(x_lo, x_hi, y_lo, y_hi, |range, cx, cy| {
            let (dx, dy) = (cx - ant.x_m, cy - ant.y_m);
            let cu = dx * c + dy * s;
            let cv = -dx * s + dy * c;
            if cu < -rc || cu > far + rc || cv.abs() > cu.max(0.0) * tan_cut + rc_side {
                return;
            }
            for i in range {
                let dx = xs[i] - ant.x_m;
                let dy = ys[i] - ant.y_m;
                let u = dx * c + dy * s;
                if u <= 0.0 {
                    continue;
                }
                let v = -dx * s + dy * c;
                if v.abs() > u * tan_cut {
                    continue;
                }
                let h2 = dx * dx + dy * dy;
                if h2 > far2 {
                    continue;
                }
                if let Some(e) = self.echo(ant, dx, dy, zs[i], u, v, h2, rcs[i], ph[i], 0.0, 0.0) {
                    out.push(e);
                }
            }
        });
        for m in movers {
            let dx = m.x_m - ant.x_m;
            let dy = m.y_m - ant.y_m;
            let u = dx * c + dy * s;
            let v = -dx * s + dy * c;
            let h2 = dx * dx + dy * dy;
            if u <= 0.0 || v.abs() > u * self.tan_cut || h2 > far2 {
                continue;
            }
            if let Some(e) = self.echo(ant, dx, dy, m.z_m, u, v, h2, m.rcs_m2, m.phase_rad, m.vx_mps, m.vy_mps) {
                out.push(e);
            }
        }
    }

    #[allow(clippy::too_many_arguments)]
    #[inline]
    fn echo(
        &self,
        ant: &Antenna,
        dx: f64,
        dy: f64,
        z: f64,
        u: f64,
        v: f64,
        h2: f64,
        rcs: f64,
        phase: f64,
        vx: f64,
        vy: f64,
    ) -> Option<Echo> {
        let dz = z - ant.z_m;
        let r2 = h2 + dz * dz;
        let r = r2.sqrt();
        if r < NEAR_CUT_M {
            return None;
        }
        // |v/u| ≤ tan(1.5·θ3): a short odd series is exact to < 1e-7 rad up to θ3 = 10°.
        let q = v / u;
        let d_az = if q.abs() < 0.27 {
            let q2 = q * q;
            q * (1.0 - q2 * (1.0 / 3.0 - q2 * (1.0 / 5.0 - q2 * (1.0 / 7.0 - q2 / 9.0))))
        } else {
            v.atan2(u)
        };
        let h = h2.sqrt();
        if !self.visible(d_az, h) {
            return None;
        }
        let amp = self.amp_1m * rcs.sqrt() / r2 * self.pattern_sine(d_az, dz / r);
        let vr = ((vx - ant.vx_mps) * dx + (vy - ant.vy_mps) * dy) / r;
        Some(Echo { amp_lsb: amp, range_m: r, radial_velocity_mps: vr, phase_rad: phase })
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::sim::scene::Scatterers;

    fn idx(sc: &Scatterers) -> CellIndex {
        CellIndex::new(sc, 8.0)
    }

    fn antenna() -> Antenna {
        Antenna { x_m: 0.0, y_m: 0.0, z_m: 3.0, beam_yaw_rad: 0.0, vx_mps: 0.0, vy_mps: 0.0 }
    }

    #[test]
    fn pattern_is_minus_6db_two_way_at_half_beamwidth() {
        let cfg = RadarConfig::k2pi();
        let b = Beam::new(&cfg, 1.0);
        let g = b.pattern(cfg.beamwidth_3db_rad() / 2.0, 0.0);
        assert!((g - 0.5).abs() < 1e-12);
    }

    #[test]
    fn wall_hides_what_is_behind() {
        let cfg = RadarConfig::k2pi();
        let mut b = Beam::new(&cfg, 1.0);
        let mut cand = Scatterers::default();
        cand.push(20.0, 0.0, 3.0, 1.0, 0.0); // in front of the wall
        cand.push(40.0, 0.0, 3.0, 1.0, 0.0); // behind it
        cand.push(30.0, 0.0, 3.0, 1.0, 0.0); // on it
        let walls = [[30.0, -10.0, 30.0, 10.0]];
        let mut out = Vec::new();
        b.gather(&antenna(), &idx(&cand), &[], &walls, &mut out);
        let ranges: Vec<f64> = out.iter().map(|e| e.range_m).collect();
        assert_eq!(ranges.len(), 2, "{ranges:?}");
        assert!((ranges[0] - 20.0).abs() < 1e-9 && (ranges[1] - 30.0).abs() < 1e-9);
    }

    #[test]
    fn radial_velocity_sign() {
        let cfg = RadarConfig::k2pi();
        let mut b = Beam::new(&cfg, 1.0);
        let mut cand = Scatterers::default();
        cand.push(20.0, 0.0, 3.0, 1.0, 0.0);
        let mut ant = antenna();
        ant.vx_mps = 2.0; // driving towards it: it approaches
        let mut out = Vec::new();
        b.gather(&ant, &idx(&cand), &[], &[], &mut out);
        assert!((out[0].radial_velocity_mps + 2.0).abs() < 1e-12);
        // A mover receding at 3 m/s on the axis.
        let m = MovingPoint { x_m: 30.0, y_m: 0.0, z_m: 3.0, rcs_m2: 1.0, phase_rad: 0.0, vx_mps: 3.0, vy_mps: 0.0 };
        out.clear();
        b.gather(&antenna(), &idx(&Scatterers::default()), &[m], &[], &mut out);
        assert!((out[0].radial_velocity_mps - 3.0).abs() < 1e-12);
    }
}
