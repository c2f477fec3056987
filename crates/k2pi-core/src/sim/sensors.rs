//! Proprioceptive sensors and the GPS reference, each a small state machine that
//! emits the messages falling in a time span, so that a run is streamed revolution by
//! revolution with O(1) state.
//!
//! - Odometer at `rate_hz`: message k at t = k/rate (k ≥ 1) carries the distance driven
//!   since message k−1 as whole encoder ticks. The continuous measured distance is
//!   D̃ += (1 + scale_error)·ΔD + N(0, noise_m_per_sqrt_m²·ΔD) per message; the message is
//!   (⌊D̃_k/tick⌋ − ⌊D̃_{k−1}/tick⌋)·tick. Summed messages never drift from D̃ by more
//!   than one tick.
//! - Compass at `rate_hz`: heading clockwise from north (radians in [0, 2π)) =
//!   true heading + bias + disturbance(x, y) + N(0, noise²). The disturbance is a
//!   smooth random field of the vehicle position (a sum of 32 random plane waves, i.e.
//!   a Gaussian field with a Gaussian covariance of length `disturbance_length_m` and
//!   standard deviation `disturbance_std_deg`): what buildings and cars do to a
//!   magnetometer. Yaw ↔ heading: yaw = π/2 − heading (converted here, once).
//! - GPS at `rate_hz` (k ≥ 0): vehicle position + N(0, noise_std_m²) per axis.
//! - Truth at the odometer rate: the true `world_from_vehicle` pose.

use super::scenario::{CompassSpec, GpsSpec, OdometerSpec};
use super::trajectory::Trajectory;
use crate::pose::wrap_angle;
use crate::rng::Rng;
use std::f64::consts::{FRAC_PI_2, TAU};

/// An odometer message: distance increment since the previous message.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct OdometerMsg {
    pub t_s: f64,
    pub distance_m: f64,
}

/// A compass message: heading clockwise from north, radians in [0, 2π).
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct CompassMsg {
    pub t_s: f64,
    pub heading_rad: f64,
}

/// A GPS fix in the world frame.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct GpsMsg {
    pub t_s: f64,
    pub x_m: f64,
    pub y_m: f64,
}

/// A true vehicle pose (`world_from_vehicle`).
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct TruthMsg {
    pub t_s: f64,
    pub x_m: f64,
    pub y_m: f64,
    pub yaw_rad: f64,
}

/// Messages whose index k satisfies k/rate < t_end, starting at `next`.
fn indices_before(next: &mut u64, rate_hz: f64, t_end_s: f64) -> std::ops::Range<u64> {
    let first = *next;
    let mut last = first;
    while (last as f64) / rate_hz < t_end_s {
        last += 1;
    }
    *next = last;
    first..last
}

/// The odometer model (see the module doc).
#[derive(Debug, Clone)]
pub struct Odometer {
    spec: OdometerSpec,
    rng: Rng,
    next: u64,
    true_prev_m: f64,
    measured_m: f64,
    ticks_prev: i64,
}

impl Odometer {
    pub fn new(spec: OdometerSpec, rng: Rng) -> Self {
        Self {
            spec,
            rng,
            next: 1,
            true_prev_m: 0.0,
            measured_m: 0.0,
            ticks_prev: 0,
        }
    }

    /// Appends the odometer messages with t < `t_end_s` to `odo`, and the truth poses at
    /// the same instants (t = 0 included for the truth) to `truth`.
    pub fn emit(&mut self, traj: &Trajectory, t_end_s: f64, odo: &mut Vec<OdometerMsg>, truth: &mut Vec<TruthMsg>) {
        if self.next == 1 && t_end_s > 0.0 {
            let s = traj.state(0.0);
            truth.push(TruthMsg { t_s: 0.0, x_m: s.pose.x_m, y_m: s.pose.y_m, yaw_rad: s.pose.yaw_rad });
        }
        for k in indices_before(&mut self.next, self.spec.rate_hz, t_end_s) {
            let t = k as f64 / self.spec.rate_hz;
            let s = traj.state(t);
            let d_true = (s.distance_m - self.true_prev_m).max(0.0);
            self.true_prev_m = s.distance_m;
            let noise = self.spec.noise_m_per_sqrt_m * d_true.sqrt() * self.rng.normal();
            self.measured_m += (1.0 + self.spec.scale_error) * d_true + noise;
            let ticks = (self.measured_m / self.spec.tick_m).floor() as i64;
            odo.push(OdometerMsg {
                t_s: t,
                distance_m: (ticks - self.ticks_prev) as f64 * self.spec.tick_m,
            });
            self.ticks_prev = ticks;
            truth.push(TruthMsg { t_s: t, x_m: s.pose.x_m, y_m: s.pose.y_m, yaw_rad: s.pose.yaw_rad });
        }
    }
}

const DISTURBANCE_WAVES: usize = 32;

/// The compass model (see the module doc).
#[derive(Debug, Clone)]
pub struct Compass {
    spec: CompassSpec,
    rng: Rng,
    next: u64,
    /// Plane waves of the disturbance field: (kx, ky, phase).
    waves: Vec<(f64, f64, f64)>,
    /// This seed's constant bias (rad): `bias_deg` plus the `bias_std_deg` draw.
    bias_rad: f64,
}

impl Compass {
    pub fn new(spec: CompassSpec, mut rng: Rng) -> Self {
        let mut field_rng = rng.fork(1);
        // Random Fourier features of a Gaussian covariance exp(−d²/(2L²)): k ~ N(0, 1/L²).
        let waves = (0..DISTURBANCE_WAVES)
            .map(|_| {
                let kx = field_rng.normal() / spec.disturbance_length_m;
                let ky = field_rng.normal() / spec.disturbance_length_m;
                (kx, ky, field_rng.uniform() * TAU)
            })
            .collect();
        let _ = rng.next_u64();
        // Its own stream: the noise and the field are the same whatever bias_std_deg is.
        let draw = if spec.bias_std_deg > 0.0 { rng.fork(2).normal() * spec.bias_std_deg } else { 0.0 };
        let bias_rad = (spec.bias_deg + draw).to_radians();
        Self { spec, rng, next: 0, waves, bias_rad }
    }

    /// This seed's constant bias (rad), heading clockwise from north like the readings.
    pub fn bias_rad(&self) -> f64 {
        self.bias_rad
    }

    /// The local disturbance at a world position (rad).
    pub fn disturbance_rad(&self, x_m: f64, y_m: f64) -> f64 {
        let amp = self.spec.disturbance_std_deg.to_radians() * (2.0 / DISTURBANCE_WAVES as f64).sqrt();
        self.waves
            .iter()
            .map(|&(kx, ky, ph)| (kx * x_m + ky * y_m + ph).cos())
            .sum::<f64>()
            * amp
    }

    /// Appends the compass messages with t < `t_end_s`.
    pub fn emit(&mut self, traj: &Trajectory, t_end_s: f64, out: &mut Vec<CompassMsg>) {
        for k in indices_before(&mut self.next, self.spec.rate_hz, t_end_s) {
            let t = k as f64 / self.spec.rate_hz;
            let s = traj.state(t);
            let heading_true = FRAC_PI_2 - s.pose.yaw_rad;
            let h = heading_true
                + self.bias_rad
                + self.disturbance_rad(s.pose.x_m, s.pose.y_m)
                + self.spec.noise_std_deg.to_radians() * self.rng.normal();
            out.push(CompassMsg { t_s: t, heading_rad: wrap_angle(h).rem_euclid(TAU) });
        }
    }
}

/// The GPS model (see the module doc).
#[derive(Debug, Clone)]
pub struct Gps {
    spec: GpsSpec,
    rng: Rng,
    next: u64,
}

impl Gps {
    pub fn new(spec: GpsSpec, rng: Rng) -> Self {
        Self { spec, rng, next: 0 }
    }

    /// Appends the GPS fixes with t < `t_end_s`.
    pub fn emit(&mut self, traj: &Trajectory, t_end_s: f64, out: &mut Vec<GpsMsg>) {
        for k in indices_before(&mut self.next, self.spec.rate_hz, t_end_s) {
            let t = k as f64 / self.spec.rate_hz;
            let s = traj.state(t);
            out.push(GpsMsg {
                t_s: t,
                x_m: s.pose.x_m + self.spec.noise_std_m * self.rng.normal(),
                y_m: s.pose.y_m + self.spec.noise_std_m * self.rng.normal(),
            });
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::sim::scenario::Scenario;

    fn straight() -> Trajectory {
        let s = Scenario::from_toml_str("[trajectory]\nwaypoints = [[0,0],[400,0]]\nspeed_kmh = 12\n").unwrap();
        Trajectory::new(&s.trajectory).unwrap()
    }

    #[test]
    fn odometer_scale_and_noise() {
        let traj = straight();
        let spec = OdometerSpec { rate_hz: 50.0, scale_error: 0.02, noise_m_per_sqrt_m: 0.01, tick_m: 1e-4 };
        let mut odo = Odometer::new(spec, Rng::new(3));
        let (mut msgs, mut truth) = (Vec::new(), Vec::new());
        odo.emit(&traj, traj.duration_s(), &mut msgs, &mut truth);
        let total: f64 = msgs.iter().map(|m| m.distance_m).sum();
        let true_total = traj.state(traj.duration_s()).distance_m;
        // Expected (1.02)·400 m; the random walk adds ≈ 0.01·√400 = 0.2 m std.
        assert!((total - 1.02 * true_total).abs() < 0.8, "{total} vs {}", 1.02 * true_total);
        assert_eq!(truth.len(), msgs.len() + 1);
    }

    #[test]
    fn compass_heading_is_clockwise_from_north() {
        let traj = straight(); // drives east: heading π/2
        let spec = CompassSpec { rate_hz: 10.0, bias_deg: 0.0, bias_std_deg: 0.0, noise_std_deg: 0.0, disturbance_std_deg: 0.0, disturbance_length_m: 10.0 };
        let mut c = Compass::new(spec, Rng::new(1));
        let mut out = Vec::new();
        c.emit(&traj, 5.0, &mut out);
        assert_eq!(out.len(), 50);
        for m in &out {
            assert!((m.heading_rad - FRAC_PI_2).abs() < 1e-9, "{}", m.heading_rad);
        }
    }

    #[test]
    fn compass_bias_is_drawn_per_seed_only_when_asked() {
        let traj = straight();
        let spec = |std: f64| CompassSpec { rate_hz: 10.0, bias_deg: 1.5, bias_std_deg: std, noise_std_deg: 0.5, disturbance_std_deg: 2.0, disturbance_length_m: 25.0 };
        let readings = |c: &mut Compass| {
            let mut out = Vec::new();
            c.emit(&traj, 3.0, &mut out);
            out.iter().map(|m| m.heading_rad).collect::<Vec<_>>()
        };
        // Without a spread every seed has bias_deg.
        for seed in 0..5 {
            assert_eq!(Compass::new(spec(0.0), Rng::new(seed)).bias_rad(), 1.5f64.to_radians());
        }
        // With one, the draws have the asked mean and spread over many seeds …
        let b: Vec<f64> = (0..4000).map(|s| Compass::new(spec(2.0), Rng::new(s)).bias_rad().to_degrees()).collect();
        let mean = b.iter().sum::<f64>() / b.len() as f64;
        let sd = (b.iter().map(|v| (v - mean) * (v - mean)).sum::<f64>() / (b.len() - 1) as f64).sqrt();
        assert!((mean - 1.5).abs() < 0.1, "mean {mean}");
        assert!((sd - 2.0).abs() < 0.1, "sd {sd}");
        // … and the noise and the disturbance field are the ones of the same seed without it:
        // the readings differ by the bias difference alone.
        let mut a = Compass::new(spec(0.0), Rng::new(7));
        let mut c = Compass::new(spec(2.0), Rng::new(7));
        let shift = c.bias_rad() - a.bias_rad();
        assert!(shift.abs() > 1e-6);
        for (x, y) in readings(&mut a).iter().zip(readings(&mut c)) {
            assert!((wrap_angle(y - x) - shift).abs() < 1e-12);
        }
    }
}
