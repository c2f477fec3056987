//! The vehicle's drive: a path through waypoints with rounded corners (continuous
//! heading), a speed profile limited by the cruise speed, the longitudinal and lateral
//! accelerations, with stops, driven once (open path) or `laps` times (closed loop).
//!
//! The path is sampled every [`PATH_STEP_M`]; between samples positions and headings
//! are interpolated linearly in time, so the speed is constant inside a sample step and
//! equals the displacement rate (the Doppler the simulator uses is consistent with the
//! poses). A closed loop starts and ends each lap at rest at the tangent point after
//! waypoint 0 (the lap boundary is a stop of zero duration), so every lap is identical
//! and only one lap is stored: memory does not grow with the number of laps.
//!
//! Poses are `world_from_vehicle` (x east, y north, yaw CCW from +x).

use super::scenario::TrajectorySpec;
use crate::error::{K2piError, Result};
use crate::pose::{Pose2, wrap_angle};

/// Spacing of the path samples (m).
pub const PATH_STEP_M: f64 = 0.1;

/// The vehicle state at one instant.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct VehicleState {
    /// `world_from_vehicle`.
    pub pose: Pose2,
    /// Forward speed (m/s), ≥ 0.
    pub speed_mps: f64,
    /// Yaw rate (rad/s, CCW positive).
    pub yaw_rate_radps: f64,
    /// Distance driven since the start (m).
    pub distance_m: f64,
}

#[derive(Debug, Clone, Copy)]
struct Sample {
    s_m: f64,
    x_m: f64,
    y_m: f64,
    yaw_rad: f64,
    /// Arrival time at this sample (s since the lap start).
    t_arrive_s: f64,
    /// Departure time (later than arrival at a stop).
    t_depart_s: f64,
}

/// A drive, sampled once; `state(t)` is O(log n).
#[derive(Debug, Clone)]
pub struct Trajectory {
    samples: Vec<Sample>,
    lap_duration_s: f64,
    lap_length_m: f64,
    laps: usize,
}

impl Trajectory {
    /// Builds the drive of a scenario's `[trajectory]` table.
    pub fn new(spec: &TrajectorySpec) -> Result<Self> {
        let wps = &spec.waypoints;
        if wps.len() == 1 {
            let yaw = std::f64::consts::FRAC_PI_2 - spec.heading_deg.to_radians();
            let s = Sample {
                s_m: 0.0,
                x_m: wps[0][0],
                y_m: wps[0][1],
                yaw_rad: wrap_angle(yaw),
                t_arrive_s: 0.0,
                t_depart_s: spec.duration_s,
            };
            return Ok(Self {
                samples: vec![s],
                lap_duration_s: spec.duration_s,
                lap_length_m: 0.0,
                laps: 1,
            });
        }
        let (pts, stop_idx) = sample_path(spec)?;
        let n = pts.len();
        let v_cruise = spec.speed_kmh / 3.6;
        // Speed limit per sample from the curvature (lateral acceleration).
        let mut vmax = vec![v_cruise; n];
        for i in 1..n.saturating_sub(1) {
            let ds = pts[i + 1].0 - pts[i - 1].0;
            if ds > 0.0 {
                let dyaw = wrap_angle(pts[i + 1].3 - pts[i - 1].3).abs();
                let kappa = dyaw / ds;
                if kappa > 1e-9 {
                    vmax[i] = vmax[i].min((spec.lateral_accel_mps2 / kappa).sqrt());
                }
            }
        }
        vmax[0] = 0.0;
        vmax[n - 1] = 0.0;
        let mut dwell = vec![0.0; n];
        for &(i, d) in &stop_idx {
            vmax[i] = 0.0;
            dwell[i] += d;
        }
        // Forward then backward pass with the longitudinal acceleration limit.
        let a = spec.accel_mps2;
        let mut v = vmax.clone();
        for i in 1..n {
            let ds = pts[i].0 - pts[i - 1].0;
            v[i] = v[i].min((v[i - 1] * v[i - 1] + 2.0 * a * ds).sqrt());
        }
        for i in (0..n - 1).rev() {
            let ds = pts[i + 1].0 - pts[i].0;
            v[i] = v[i].min((v[i + 1] * v[i + 1] + 2.0 * a * ds).sqrt());
        }
        let mut samples = Vec::with_capacity(n);
        let mut t = 0.0;
        for i in 0..n {
            if i > 0 {
                let ds = pts[i].0 - pts[i - 1].0;
                if ds > 0.0 {
                    t += segment_time_s(ds, v[i - 1], v[i], a)?;
                }
            }
            let t_arrive = t;
            t += dwell[i];
            samples.push(Sample {
                s_m: pts[i].0,
                x_m: pts[i].1,
                y_m: pts[i].2,
                yaw_rad: pts[i].3,
                t_arrive_s: t_arrive,
                t_depart_s: t,
            });
        }
        let lap_length_m = samples.last().map_or(0.0, |s| s.s_m);
        Ok(Self {
            samples,
            lap_duration_s: t,
            lap_length_m,
            laps: spec.laps,
        })
    }

    /// Total duration of the drive (s).
    pub fn duration_s(&self) -> f64 {
        self.lap_duration_s * self.laps as f64
    }

    /// Length of one lap (m).
    pub fn lap_length_m(&self) -> f64 {
        self.lap_length_m
    }

    /// The state at time `t_s` (clamped to the drive).
    pub fn state(&self, t_s: f64) -> VehicleState {
        let t_total = self.duration_s();
        let t = t_s.clamp(0.0, t_total);
        let mut lap = if self.lap_duration_s > 0.0 {
            (t / self.lap_duration_s).floor() as usize
        } else {
            0
        };
        if lap >= self.laps {
            lap = self.laps - 1;
        }
        let tl = t - lap as f64 * self.lap_duration_s;
        let base_d = lap as f64 * self.lap_length_m;
        let ss = &self.samples;
        // Last sample whose arrival is ≤ tl.
        let i = ss.partition_point(|s| s.t_arrive_s <= tl).saturating_sub(1);
        let si = ss[i];
        if tl <= si.t_depart_s || i + 1 >= ss.len() {
            return VehicleState {
                pose: Pose2::new(si.x_m, si.y_m, si.yaw_rad),
                speed_mps: 0.0,
                yaw_rate_radps: 0.0,
                distance_m: base_d + si.s_m,
            };
        }
        let sj = ss[i + 1];
        let dt = sj.t_arrive_s - si.t_depart_s;
        let alpha = if dt > 0.0 { (tl - si.t_depart_s) / dt } else { 1.0 };
        let dyaw = wrap_angle(sj.yaw_rad - si.yaw_rad);
        VehicleState {
            pose: Pose2::new(
                si.x_m + alpha * (sj.x_m - si.x_m),
                si.y_m + alpha * (sj.y_m - si.y_m),
                si.yaw_rad + alpha * dyaw,
            ),
            speed_mps: if dt > 0.0 { (sj.s_m - si.s_m) / dt } else { 0.0 },
            yaw_rate_radps: if dt > 0.0 { dyaw / dt } else { 0.0 },
            distance_m: base_d + si.s_m + alpha * (sj.s_m - si.s_m),
        }
    }
}

/// Time to cover `ds` from speed `v0` to `v1` with acceleration at most `a`: a
/// constant-acceleration ramp between the two speeds, then (if the distance allows) a
/// cruise at the higher one.
fn segment_time_s(ds: f64, v0: f64, v1: f64, a: f64) -> Result<f64> {
    let (lo, hi) = if v0 < v1 { (v0, v1) } else { (v1, v0) };
    if hi <= 1e-12 {
        return Err(K2piError::numerical("trajectory", "zero speed between two path samples"));
    }
    let d_ramp = (hi * hi - lo * lo) / (2.0 * a);
    if d_ramp < ds {
        Ok((hi - lo) / a + (ds - d_ramp) / hi)
    } else {
        Ok(2.0 * ds / (v0 + v1))
    }
}

/// One path primitive: a straight leg or a circular arc.
enum Prim {
    Line { x0: f64, y0: f64, x1: f64, y1: f64 },
    Arc { cx: f64, cy: f64, r: f64, a0: f64, sweep: f64 },
}

impl Prim {
    fn length(&self) -> f64 {
        match *self {
            Prim::Line { x0, y0, x1, y1 } => (x1 - x0).hypot(y1 - y0),
            Prim::Arc { r, sweep, .. } => r * sweep.abs(),
        }
    }

    /// Point and heading at distance `u` along the primitive.
    fn at(&self, u: f64) -> (f64, f64, f64) {
        match *self {
            Prim::Line { x0, y0, x1, y1 } => {
                let l = (x1 - x0).hypot(y1 - y0).max(1e-12);
                let (dx, dy) = ((x1 - x0) / l, (y1 - y0) / l);
                (x0 + dx * u, y0 + dy * u, dy.atan2(dx))
            }
            Prim::Arc { cx, cy, r, a0, sweep } => {
                let a = a0 + sweep.signum() * u / r;
                let heading = a + sweep.signum() * std::f64::consts::FRAC_PI_2;
                (cx + r * a.cos(), cy + r * a.sin(), wrap_angle(heading))
            }
        }
    }
}

/// Corner fillet at vertex `p` between incoming direction `d_in` and outgoing `d_out`:
/// (tangent-in point, tangent-out point, arc) or None for a straight-through vertex.
/// A corner fillet: tangent-in point, tangent-out point, arc.
type Fillet = ([f64; 2], [f64; 2], Prim);

fn fillet(p: [f64; 2], d_in: [f64; 2], d_out: [f64; 2], r_wanted: f64, max_cut: f64) -> Option<Fillet> {
    let turn = wrap_angle(d_out[1].atan2(d_out[0]) - d_in[1].atan2(d_in[0]));
    if turn.abs() < 1e-6 {
        return None;
    }
    let half_tan = (turn.abs() / 2.0).tan();
    let r = r_wanted.min(max_cut / half_tan);
    let cut = r * half_tan;
    let t_in = [p[0] - d_in[0] * cut, p[1] - d_in[1] * cut];
    let t_out = [p[0] + d_out[0] * cut, p[1] + d_out[1] * cut];
    // Centre: left of the incoming direction for a left (CCW) turn.
    let side = turn.signum();
    let (nx, ny) = (-d_in[1] * side, d_in[0] * side);
    let (cx, cy) = (t_in[0] + nx * r, t_in[1] + ny * r);
    let a0 = (t_in[1] - cy).atan2(t_in[0] - cx);
    Some((t_in, t_out, Prim::Arc { cx, cy, r, a0, sweep: turn }))
}

fn unit(a: [f64; 2], b: [f64; 2]) -> Result<([f64; 2], f64)> {
    let (dx, dy) = (b[0] - a[0], b[1] - a[1]);
    let l = dx.hypot(dy);
    if l < 1e-6 {
        return Err(K2piError::invalid(
            "scenario.trajectory.waypoints",
            format!("two consecutive waypoints coincide at ({}, {})", a[0], a[1]),
        ));
    }
    Ok(([dx / l, dy / l], l))
}

type PathPoint = (f64, f64, f64, f64); // (s, x, y, yaw)
/// A stop: (path sample index, dwell in s).
type Stop = (usize, f64);

#[allow(clippy::needless_range_loop)] // vertex, leg and fillet indices go together
/// Samples the filleted path; returns the samples and the (sample index, dwell) of each stop.
fn sample_path(spec: &TrajectorySpec) -> Result<(Vec<PathPoint>, Vec<Stop>)> {
    let w = &spec.waypoints;
    let n = w.len();
    let n_legs = if spec.closed { n } else { n - 1 };
    let mut dirs = Vec::with_capacity(n_legs);
    let mut lens = Vec::with_capacity(n_legs);
    for k in 0..n_legs {
        let (d, l) = unit(w[k], w[(k + 1) % n])?;
        dirs.push(d);
        lens.push(l);
    }
    // Fillet of each vertex that has two legs.
    let mut fil: Vec<Option<Fillet>> = Vec::with_capacity(n);
    for v in 0..n {
        let (lin, lout) = if spec.closed {
            ((v + n_legs - 1) % n_legs, v % n_legs)
        } else if v == 0 || v == n - 1 {
            fil.push(None);
            continue;
        } else {
            (v - 1, v)
        };
        let turn = wrap_angle(dirs[lout][1].atan2(dirs[lout][0]) - dirs[lin][1].atan2(dirs[lin][0]));
        if turn.abs() > 179.0f64.to_radians() {
            return Err(K2piError::invalid(
                "scenario.trajectory.waypoints",
                format!("the path reverses at waypoint {v}; add an intermediate waypoint for a U-turn"),
            ));
        }
        let max_cut = 0.5 * lens[lin].min(lens[lout]);
        fil.push(fillet(w[v], dirs[lin], dirs[lout], spec.turn_radius_m, max_cut));
    }
    // Primitives in driving order, and the primitive index where each waypoint lies.
    let mut prims: Vec<Prim> = Vec::new();
    let mut wp_prim: Vec<Option<(usize, f64)>> = vec![None; n]; // (prim, fraction)
    let starts: Vec<[f64; 2]> = (0..n)
        .map(|v| match &fil[v] {
            Some((_, t_out, _)) => *t_out,
            None => w[v],
        })
        .collect();
    let ends: Vec<[f64; 2]> = (0..n)
        .map(|v| match &fil[v] {
            Some((t_in, _, _)) => *t_in,
            None => w[v],
        })
        .collect();
    if !spec.closed {
        wp_prim[0] = Some((0, 0.0));
    }
    for k in 0..n_legs {
        let a = starts[k];
        let vb = (k + 1) % n;
        let b = ends[vb];
        prims.push(Prim::Line { x0: a[0], y0: a[1], x1: b[0], y1: b[1] });
        match fil[vb].take() {
            Some((_, _, arc)) => {
                prims.push(arc);
                wp_prim[vb] = Some((prims.len() - 1, 0.5));
            }
            None => wp_prim[vb] = Some((prims.len() - 1, 1.0)),
        }
    }
    // Sample every PATH_STEP_M, keeping each primitive's end point.
    let mut pts: Vec<PathPoint> = Vec::new();
    let mut prim_start_s = Vec::with_capacity(prims.len());
    let mut s0 = 0.0;
    for (pi, p) in prims.iter().enumerate() {
        let l = p.length();
        prim_start_s.push(s0);
        let steps = (l / PATH_STEP_M).ceil().max(1.0) as usize;
        let first = if pi == 0 { 0 } else { 1 };
        for j in first..=steps {
            let u = l * j as f64 / steps as f64;
            let (x, y, yaw) = p.at(u);
            pts.push((s0 + u, x, y, yaw));
        }
        s0 += l;
    }
    let mut stops = Vec::new();
    for st in &spec.stops {
        let Some((pi, frac)) = wp_prim[st.waypoint] else {
            continue;
        };
        let s_target = prim_start_s[pi] + frac * prims[pi].length();
        let i = pts.partition_point(|p| p.0 < s_target).min(pts.len() - 1);
        stops.push((i, st.duration_s));
    }
    Ok((pts, stops))
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::sim::scenario::Scenario;

    fn spec(text: &str) -> TrajectorySpec {
        Scenario::from_toml_str(text).unwrap().trajectory
    }

    #[test]
    fn square_loop_is_smooth_and_closed() {
        let t = Trajectory::new(&spec(
            "[trajectory]\nwaypoints = [[0,0],[100,0],[100,100],[0,100]]\nclosed = true\nlaps = 2\nturn_radius_m = 8\nspeed_kmh = 12\n",
        ))
        .unwrap();
        // Perimeter 400 m minus the fillet savings 4·(2r − πr/2).
        let expect = 400.0 - 4.0 * (16.0 - std::f64::consts::PI * 4.0);
        assert!((t.lap_length_m() - expect).abs() < 0.05, "{}", t.lap_length_m());
        let mut prev = t.state(0.0);
        let dt = 0.01;
        let mut k = 1;
        while (k as f64) * dt < t.duration_s() {
            let s = t.state(k as f64 * dt);
            let step = (s.pose.x_m - prev.pose.x_m).hypot(s.pose.y_m - prev.pose.y_m);
            assert!(step <= 15.0 / 3.6 * dt + 1e-9, "jump {step} at {k}");
            assert!(wrap_angle(s.pose.yaw_rad - prev.pose.yaw_rad).abs() < 0.02, "yaw jump at {k}");
            assert!(s.speed_mps <= 12.0 / 3.6 + 1e-9);
            prev = s;
            k += 1;
        }
        let end = t.state(t.duration_s());
        assert!((end.distance_m - 2.0 * t.lap_length_m()).abs() < 1e-6);
        let start = t.state(0.0);
        assert!((end.pose.x_m - start.pose.x_m).abs() < 1e-9);
    }

    #[test]
    fn stops_hold_the_vehicle() {
        let t = Trajectory::new(&spec(
            "[trajectory]\nwaypoints = [[0,0],[50,0],[50,50]]\nstops = [{waypoint = 1, duration_s = 10}]\n",
        ))
        .unwrap();
        // Find a time window of ≥ 9.9 s at zero speed in the middle of the drive.
        let mut still = 0.0f64;
        let mut best = 0.0f64;
        let mut k = 0;
        while (k as f64) * 0.05 < t.duration_s() {
            let s = t.state(k as f64 * 0.05);
            if s.speed_mps == 0.0 && s.distance_m > 1.0 && s.distance_m < 90.0 {
                still += 0.05;
                best = best.max(still);
            } else {
                still = 0.0;
            }
            k += 1;
        }
        assert!(best > 9.8, "{best}");
    }
}
