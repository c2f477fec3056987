//! Dead reckoning from an odometer and a compass (the paper's §3.1), with covariance.
//!
//! # Model (also the SLAM prediction model)
//! - Compass: a heading `h` clockwise from north, `h = h_true + bias + n`, `n ~ N(0, σ_c²)`
//!   white, `bias` a constant with prior `N(bias_rad, σ_b²)`. It is converted once here:
//!   `yaw = π/2 − (h − bias_rad)` (CCW from east). The compass *sets* the yaw; it is not
//!   integrated.
//! - Odometer: a distance increment `d_meas` since the previous odometer message;
//!   `d = scale · d_meas`, with noise `σ_d² = (noise_frac·|d|)² + noise_m²`.
//! - Step on an odometer message (see [`odometry_step`]): the vehicle advances `d` along the
//!   current yaw: `x += d cos ψ`, `y += d sin ψ`. `F = ∂x'/∂x` (3×3), `G = ∂x'/∂d` (3×1).
//! - Covariance: the reckoner keeps a 4×4 covariance over (x, y, ψ, bias) so that the compass
//!   bias correlates every step correctly. An odometer step is `P ← F P Fᵀ + G σ_d² Gᵀ`
//!   (bias row unchanged); a compass message replaces ψ by the new reading, whose error is
//!   `e_bias − n`: the ψ row becomes the bias row, plus `σ_c²` on the diagonal.
//!   [`DeadReckoner::pose_at`] reports the 3×3 (x, y, ψ) block.
//! - A pose is recorded at every sensor message; `pose_at(t_s)` interpolates linearly (yaw on
//!   the shortest arc, covariance entry-wise) and is an error outside the recorded span.

use crate::error::{K2piError, Result};
use crate::pose::{Pose2, wrap_angle};
pub use nalgebra::{Matrix3, Vector3};
use nalgebra::Matrix4;
use std::f64::consts::FRAC_PI_2;

/// Noise model and calibration of the two proprioceptive sensors.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct DeadReckoningConfig {
    /// Multiplies every odometer increment (calibration).
    pub odometer_scale: f64,
    /// Odometer noise proportional to the distance (fraction of |d|, 1σ).
    pub odometer_noise_frac: f64,
    /// Odometer noise per increment independent of distance (m, 1σ).
    pub odometer_noise_m: f64,
    /// Compass white noise (rad, 1σ).
    pub compass_noise_rad: f64,
    /// Known compass bias, subtracted from every reading (rad).
    pub compass_bias_rad: f64,
    /// Uncertainty of that bias (rad, 1σ): a constant error shared by all readings.
    pub compass_bias_std_rad: f64,
}

impl Default for DeadReckoningConfig {
    fn default() -> Self {
        Self {
            odometer_scale: 1.0,
            odometer_noise_frac: 0.01,
            odometer_noise_m: 0.002,
            compass_noise_rad: 1f64.to_radians(),
            compass_bias_rad: 0.0,
            compass_bias_std_rad: 1f64.to_radians(),
        }
    }
}

impl DeadReckoningConfig {
    /// Checks that every value is finite and every σ is ≥ 0.
    pub fn validate(&self) -> Result<()> {
        let vals = [
            ("odometer_scale", self.odometer_scale),
            ("odometer_noise_frac", self.odometer_noise_frac),
            ("odometer_noise_m", self.odometer_noise_m),
            ("compass_noise_rad", self.compass_noise_rad),
            ("compass_bias_rad", self.compass_bias_rad),
            ("compass_bias_std_rad", self.compass_bias_std_rad),
        ];
        for (name, v) in vals {
            if !v.is_finite() {
                return Err(K2piError::out_of_range(name, v, "finite"));
            }
            if name != "compass_bias_rad" && v < 0.0 {
                return Err(K2piError::out_of_range(name, v, ">= 0"));
            }
        }
        if self.odometer_scale <= 0.0 {
            return Err(K2piError::out_of_range("odometer_scale", self.odometer_scale, "> 0"));
        }
        Ok(())
    }

    /// Variance of one (scaled) odometer increment `d` (m²).
    pub fn odometer_variance(&self, d_m: f64) -> f64 {
        (self.odometer_noise_frac * d_m.abs()).powi(2) + self.odometer_noise_m.powi(2)
    }
}

/// Compass heading (clockwise from north) → yaw (CCW from east), both radians.
pub fn yaw_from_heading(heading_rad: f64) -> f64 {
    wrap_angle(FRAC_PI_2 - heading_rad)
}

/// One odometry step: the pose after advancing `distance_m` along `pose.yaw_rad`, with the
/// Jacobians `F = ∂pose'/∂pose` and `G = ∂pose'/∂distance`. This is the prediction model of
/// the trajectory EKF: `P' = F P Fᵀ + G σ_d² Gᵀ`.
pub fn odometry_step(pose: &Pose2, distance_m: f64) -> (Pose2, Matrix3<f64>, Vector3<f64>) {
    let (s, c) = pose.yaw_rad.sin_cos();
    let next = Pose2::new(pose.x_m + distance_m * c, pose.y_m + distance_m * s, pose.yaw_rad);
    let f = Matrix3::new(1.0, 0.0, -distance_m * s, 0.0, 1.0, distance_m * c, 0.0, 0.0, 1.0);
    let g = Vector3::new(c, s, 0.0);
    (next, f, g)
}

/// The dead-reckoned state after one sensor message.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct ReckonedPose {
    pub t_s: f64,
    pub pose: Pose2,
    /// Covariance of (x_m, y_m, yaw_rad).
    pub covariance: Matrix3<f64>,
}

/// One odometry increment as used by the reckoner (for the SLAM prediction).
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct OdometryIncrement {
    pub t_s: f64,
    /// Scaled distance (m).
    pub distance_m: f64,
    /// Its variance (m²).
    pub variance_m2: f64,
    /// The yaw it was applied along (rad).
    pub yaw_rad: f64,
}

/// Integrates odometer increments and compass headings into poses. See the module docs.
#[derive(Debug, Clone)]
pub struct DeadReckoner {
    config: DeadReckoningConfig,
    pose: Pose2,
    /// Covariance over (x, y, ψ, bias error).
    cov: Matrix4<f64>,
    t_s: f64,
    history: Vec<ReckonedPose>,
    /// Indices into `history` of the records that carry a new position (the initial one and
    /// every odometer message): positions are interpolated between these only.
    position_records: Vec<usize>,
    increments: Vec<OdometryIncrement>,
}

impl DeadReckoner {
    /// Starts at `initial` (world_from_vehicle) at `t0_s` with covariance `initial_cov` of
    /// (x, y, yaw). The first compass message replaces the initial yaw.
    pub fn new(config: DeadReckoningConfig, t0_s: f64, initial: Pose2, initial_cov: Matrix3<f64>) -> Result<Self> {
        config.validate()?;
        if !t0_s.is_finite() {
            return Err(K2piError::out_of_range("t0_s", t0_s, "finite"));
        }
        if !initial.to_array().iter().all(|v| v.is_finite()) || !initial_cov.iter().all(|v| v.is_finite()) {
            return Err(K2piError::invalid("initial pose", "pose and covariance must be finite"));
        }
        let mut cov = Matrix4::zeros();
        cov.fixed_view_mut::<3, 3>(0, 0).copy_from(&initial_cov);
        cov[(3, 3)] = config.compass_bias_std_rad.powi(2);
        let mut r = Self {
            config,
            pose: initial,
            cov,
            t_s: t0_s,
            history: Vec::new(),
            position_records: vec![0],
            increments: Vec::new(),
        };
        r.record();
        Ok(r)
    }

    fn record(&mut self) {
        self.history.push(ReckonedPose {
            t_s: self.t_s,
            pose: self.pose,
            covariance: self.cov.fixed_view::<3, 3>(0, 0).into_owned(),
        });
    }

    fn check_time(&self, what: &str, t_s: f64) -> Result<()> {
        if !t_s.is_finite() {
            return Err(K2piError::NonFinite {
                what: what.to_string(),
                index: self.history.len(),
            });
        }
        if t_s < self.t_s {
            return Err(K2piError::Time {
                what: what.to_string(),
                message: format!("message at {t_s} s is older than the last one at {} s", self.t_s),
            });
        }
        Ok(())
    }

    /// Applies one odometer message: `distance_m` travelled since the previous one.
    pub fn push_odometer(&mut self, t_s: f64, distance_m: f64) -> Result<()> {
        self.check_time("odometer t_s", t_s)?;
        if !distance_m.is_finite() {
            return Err(K2piError::out_of_range("odometer distance_m", distance_m, "finite"));
        }
        let d = self.config.odometer_scale * distance_m;
        let var = self.config.odometer_variance(d);
        let (next, f, g) = odometry_step(&self.pose, d);
        let mut f4 = Matrix4::identity();
        f4.fixed_view_mut::<3, 3>(0, 0).copy_from(&f);
        let mut g4 = nalgebra::Vector4::zeros();
        g4.fixed_rows_mut::<3>(0).copy_from(&g);
        self.cov = f4 * self.cov * f4.transpose() + g4 * g4.transpose() * var;
        self.increments.push(OdometryIncrement {
            t_s,
            distance_m: d,
            variance_m2: var,
            yaw_rad: self.pose.yaw_rad,
        });
        self.pose = next;
        self.t_s = t_s;
        self.position_records.push(self.history.len());
        self.record();
        Ok(())
    }

    /// Applies one compass message: heading clockwise from north (rad).
    pub fn push_compass(&mut self, t_s: f64, heading_rad: f64) -> Result<()> {
        self.check_time("compass t_s", t_s)?;
        if !heading_rad.is_finite() {
            return Err(K2piError::out_of_range("compass heading_rad", heading_rad, "finite"));
        }
        self.pose.yaw_rad = yaw_from_heading(heading_rad - self.config.compass_bias_rad);
        // New yaw error = bias error − fresh noise: copy the bias row/column into the yaw one.
        for k in 0..4 {
            let v = self.cov[(3, k)];
            self.cov[(2, k)] = v;
            self.cov[(k, 2)] = v;
        }
        self.cov[(2, 2)] = self.cov[(3, 3)] + self.config.compass_noise_rad.powi(2);
        self.t_s = t_s;
        self.record();
        Ok(())
    }

    /// Feeds two time-ordered message streams, merged by time (odometer first on ties: its
    /// increment was travelled before that instant, along the previous heading).
    pub fn push_streams(&mut self, odometer: &[(f64, f64)], compass: &[(f64, f64)]) -> Result<()> {
        crate::scan::check_times("odometer t_s", &odometer.iter().map(|m| m.0).collect::<Vec<_>>())?;
        crate::scan::check_times("compass t_s", &compass.iter().map(|m| m.0).collect::<Vec<_>>())?;
        let (mut i, mut j) = (0, 0);
        while i < odometer.len() || j < compass.len() {
            let take_compass = match (odometer.get(i), compass.get(j)) {
                (Some(o), Some(c)) => c.0 < o.0,
                (None, Some(_)) => true,
                _ => false,
            };
            if take_compass {
                let (t, h) = compass[j];
                self.push_compass(t, h)?;
                j += 1;
            } else {
                let (t, d) = odometer[i];
                self.push_odometer(t, d)?;
                i += 1;
            }
        }
        Ok(())
    }

    /// The latest pose and its time.
    pub fn current(&self) -> ReckonedPose {
        match self.history.last() {
            Some(p) => *p,
            None => ReckonedPose {
                t_s: self.t_s,
                pose: self.pose,
                covariance: self.cov.fixed_view::<3, 3>(0, 0).into_owned(),
            },
        }
    }

    /// Every recorded pose (one per sensor message, plus the initial one).
    pub fn history(&self) -> &[ReckonedPose] {
        &self.history
    }

    /// Every odometry increment applied (for the SLAM prediction).
    pub fn increments(&self) -> &[OdometryIncrement] {
        &self.increments
    }

    /// The recorded time span (first, last).
    pub fn span_s(&self) -> (f64, f64) {
        let first = self.history.first().map_or(self.t_s, |p| p.t_s);
        (first, self.t_s)
    }

    /// The pose at `t_s`, interpolated between the recorded poses around it; an error
    /// outside the recorded span.
    pub fn pose_at(&self, t_s: f64) -> Result<ReckonedPose> {
        let (t0, t1) = self.span_s();
        if !(t_s >= t0 && t_s <= t1) {
            return Err(K2piError::Time {
                what: "pose_at".to_string(),
                message: format!("t_s = {t_s} s is outside the dead-reckoned span {t0}..{t1} s"),
            });
        }
        let h = &self.history;
        // Last record with time <= t_s (records at equal time: the later one wins).
        let k = h.partition_point(|p| p.t_s <= t_s).saturating_sub(1);
        let a = h[k];
        let Some(b) = h.get(k + 1) else {
            return Ok(ReckonedPose { t_s, ..a });
        };
        let dt = b.t_s - a.t_s;
        let alpha = if dt > 0.0 { (t_s - a.t_s) / dt } else { 1.0 };
        let mut pose = a.pose.interpolate(&b.pose, alpha);
        // Position: between the position-carrying records around t_s (a compass record only
        // repeats the last position, which would make the track stall between odometer
        // messages); held after the last odometer message.
        let pr = &self.position_records;
        let m = pr.partition_point(|&k| h[k].t_s <= t_s).saturating_sub(1);
        if let (Some(pa), Some(pb)) = (pr.get(m).and_then(|&k| h.get(k)), pr.get(m + 1).and_then(|&k| h.get(k))) {
            let dtp = pb.t_s - pa.t_s;
            let beta = if dtp > 0.0 { ((t_s - pa.t_s) / dtp).clamp(0.0, 1.0) } else { 1.0 };
            pose.x_m = pa.pose.x_m + beta * (pb.pose.x_m - pa.pose.x_m);
            pose.y_m = pa.pose.y_m + beta * (pb.pose.y_m - pa.pose.y_m);
        } else if let Some(pa) = pr.get(m).and_then(|&k| h.get(k)) {
            pose.x_m = pa.pose.x_m;
            pose.y_m = pa.pose.y_m;
        }
        Ok(ReckonedPose {
            t_s,
            pose,
            covariance: a.covariance * (1.0 - alpha) + b.covariance * alpha,
        })
    }

    /// Drops the records that no query at or after `t_s` can need, so that a long run keeps
    /// a bounded history: every record older than the last one at or before `t_s` (and older
    /// than the last *position* record at or before it, which positions are interpolated
    /// from), with the odometry increments applied before the first kept record.
    /// `pose_at(t)` is unchanged for every `t ≥ t_s`; afterwards `span_s().0` is the first
    /// kept record's time (≤ `t_s`), and a query before it is an error as before.
    /// Returns the number of history records dropped. A non-finite `t_s` is an error.
    pub fn forget_before(&mut self, t_s: f64) -> Result<usize> {
        if !t_s.is_finite() {
            return Err(K2piError::out_of_range("forget_before t_s", t_s, "finite"));
        }
        let h = &self.history;
        let k = h.partition_point(|p| p.t_s <= t_s).saturating_sub(1);
        let pr = &self.position_records;
        let m = pr.partition_point(|&i| h.get(i).is_some_and(|p| p.t_s <= t_s)).saturating_sub(1);
        let cut = match pr.get(m) {
            Some(&i) => k.min(i),
            None => k,
        };
        if cut == 0 {
            return Ok(0);
        }
        let t_first = h[cut].t_s;
        self.history.drain(..cut);
        self.position_records.retain(|&i| i >= cut);
        for i in &mut self.position_records {
            *i -= cut;
        }
        let n_inc = self.increments.partition_point(|inc| inc.t_s < t_first);
        self.increments.drain(..n_inc);
        Ok(cut)
    }

    /// `pose_at` for many times.
    pub fn poses_at(&self, t_s: &[f64]) -> Result<Vec<ReckonedPose>> {
        t_s.iter().map(|&t| self.pose_at(t)).collect()
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn forget_before_keeps_every_later_pose_and_bounds_the_history() {
        let mut full = DeadReckoner::new(DeadReckoningConfig::default(), 0.0, Pose2::new(1.0, 2.0, 0.3), Matrix3::identity() * 1e-4).unwrap();
        let mut trimmed = full.clone();
        let mut max_len = 0;
        for i in 1..=3000 {
            let t = i as f64 * 0.02;
            for r in [&mut full, &mut trimmed] {
                r.push_odometer(t, 0.05).unwrap();
                if i % 5 == 0 {
                    r.push_compass(t + 0.001, 0.01 * (t * 0.3).sin()).unwrap();
                }
            }
            if i % 50 == 0 {
                trimmed.forget_before(t - 2.0).unwrap();
                max_len = max_len.max(trimmed.history().len());
                // Every time at or after the cut, between records and on them, is unchanged.
                for j in 0..=400 {
                    let tq = ((t - 2.0).max(0.0) + j as f64 * 0.005).min(full.span_s().1);
                    let a = full.pose_at(tq).unwrap();
                    let b = trimmed.pose_at(tq).unwrap();
                    assert_eq!(a.pose.to_array(), b.pose.to_array(), "pose at {tq}");
                    assert_eq!(a.covariance, b.covariance, "covariance at {tq}");
                }
                assert!(trimmed.span_s().0 <= (t - 2.0).max(0.0));
                assert!(trimmed.pose_at(t - 2.5).is_err() || trimmed.span_s().0 <= t - 2.5);
            }
        }
        // 2 s of 50 Hz odometer + 10 Hz compass, plus the records up to the next trim.
        assert!(max_len < 250, "history grew to {max_len}");
        assert_eq!(full.history().len(), 3000 + 600 + 1);
        assert!(trimmed.increments().len() < 250);
        assert!(trimmed.forget_before(f64::NAN).is_err());
        assert_eq!(trimmed.forget_before(-1.0).unwrap(), 0);
    }
    use crate::rng::Rng;
    use std::f64::consts::PI;

    #[test]
    fn straight_north_and_square() {
        let cfg = DeadReckoningConfig::default();
        let mut dr = DeadReckoner::new(cfg, 0.0, Pose2::identity(), Matrix3::zeros()).unwrap();
        dr.push_compass(0.0, 0.0).unwrap(); // facing north
        for k in 1..=10 {
            dr.push_odometer(k as f64 * 0.1, 0.5).unwrap();
        }
        let p = dr.current().pose;
        assert!((p.x_m).abs() < 1e-12 && (p.y_m - 5.0).abs() < 1e-12);
        assert!((p.yaw_rad - PI / 2.0).abs() < 1e-12);
        dr.push_compass(1.0, PI / 2.0).unwrap(); // east
        dr.push_odometer(1.1, 2.0).unwrap();
        let p = dr.current().pose;
        assert!((p.x_m - 2.0).abs() < 1e-12 && (p.y_m - 5.0).abs() < 1e-12);
        let mid = dr.pose_at(0.55).unwrap().pose;
        assert!((mid.y_m - 2.75).abs() < 1e-12);
        assert!(dr.pose_at(1.2).is_err() && dr.pose_at(-0.1).is_err());
        assert!(matches!(dr.push_odometer(0.5, 1.0), Err(K2piError::Time { .. })));
    }

    #[test]
    fn position_is_interpolated_between_odometer_messages() {
        let mut dr = DeadReckoner::new(DeadReckoningConfig::default(), 0.0, Pose2::identity(), Matrix3::zeros()).unwrap();
        dr.push_compass(0.0, FRAC_PI_2).unwrap(); // east
        dr.push_odometer(1.0, 1.0).unwrap();
        dr.push_compass(1.5, FRAC_PI_2).unwrap(); // only repeats the position
        dr.push_odometer(2.0, 1.0).unwrap();
        let p = dr.pose_at(1.25).unwrap().pose;
        assert!((p.x_m - 1.25).abs() < 1e-12, "{}", p.x_m);
        let p = dr.pose_at(1.75).unwrap().pose;
        assert!((p.x_m - 1.75).abs() < 1e-12, "{}", p.x_m);
    }

    /// Monte Carlo: the propagated covariance matches the spread of simulated runs.
    #[test]
    fn covariance_matches_monte_carlo() {
        let cfg = DeadReckoningConfig {
            odometer_noise_frac: 0.05,
            odometer_noise_m: 0.01,
            compass_noise_rad: 2f64.to_radians(),
            compass_bias_std_rad: 3f64.to_radians(),
            ..Default::default()
        };
        let truth_heading = |k: usize| 0.3 + 0.02 * k as f64;
        let runs = 3000;
        let mut rng = Rng::new(11);
        let mut finals = Vec::new();
        let mut predicted = Matrix3::zeros();
        for run in 0..runs {
            let bias = rng.gaussian(0.0, cfg.compass_bias_std_rad);
            let mut dr = DeadReckoner::new(cfg, 0.0, Pose2::identity(), Matrix3::zeros()).unwrap();
            let mut t = 0.0;
            for k in 0..40 {
                let h = truth_heading(k) + bias + rng.gaussian(0.0, cfg.compass_noise_rad);
                dr.push_compass(t, h).unwrap();
                let d = 0.5;
                let dn = d + rng.gaussian(0.0, cfg.odometer_variance(d).sqrt());
                t += 0.1;
                dr.push_odometer(t, dn).unwrap();
            }
            let c = dr.current();
            finals.push(c.pose);
            if run == 0 {
                predicted = c.covariance;
            }
        }
        // Truth by the same recursion without noise.
        let mut truth = Pose2::identity();
        for k in 0..40 {
            truth.yaw_rad = yaw_from_heading(truth_heading(k));
            truth = odometry_step(&truth, 0.5).0;
        }
        let mut emp = Matrix3::zeros();
        for p in &finals {
            let e = Vector3::new(p.x_m - truth.x_m, p.y_m - truth.y_m, wrap_angle(p.yaw_rad - truth.yaw_rad));
            emp += e * e.transpose() / runs as f64;
        }
        for (a, b) in [(0, 0), (1, 1), (2, 2), (0, 1)] {
            let scale = (predicted[(a, a)] * predicted[(b, b)]).sqrt();
            assert!(
                (emp[(a, b)] - predicted[(a, b)]).abs() < 0.12 * scale,
                "({a},{b}) empirical {} vs predicted {}",
                emp[(a, b)],
                predicted[(a, b)]
            );
        }
    }

    #[test]
    fn jacobian_matches_finite_difference() {
        let p = Pose2::new(1.0, 2.0, 0.7);
        let d = 1.3;
        let (_, f, g) = odometry_step(&p, d);
        let h = 1e-6;
        let base = odometry_step(&p, d).0.to_array();
        for k in 0..3 {
            let mut q = p.to_array();
            q[k] += h;
            let moved = odometry_step(&Pose2::new(q[0], q[1], q[2]), d).0.to_array();
            for r in 0..3 {
                assert!(((moved[r] - base[r]) / h - f[(r, k)]).abs() < 1e-5);
            }
        }
        let moved = odometry_step(&p, d + h).0.to_array();
        for r in 0..3 {
            assert!(((moved[r] - base[r]) / h - g[r]).abs() < 1e-5);
        }
    }
}
