//! Planar rigid poses (SE(2)).
//!
//! Conventions (fixed here, used everywhere):
//! - A `Pose2` named `world_from_vehicle` maps vehicle-frame coordinates to world-frame
//!   coordinates: `p_world = R(yaw) · p_vehicle + t`.
//! - World frame: x east, y north. Yaw is counter-clockwise from the x axis, radians,
//!   wrapped to (−π, π].
//! - Composition reads right to left like the names: `a_from_c = a_from_b.compose(&b_from_c)`.

use std::f64::consts::{PI, TAU};

/// Wraps an angle to (−π, π].
pub fn wrap_angle(a_rad: f64) -> f64 {
    let mut a = a_rad.rem_euclid(TAU); // [0, 2π)
    if a > PI {
        a -= TAU;
    }
    a
}

/// A rigid transform of the plane: translation (x_m, y_m) and rotation yaw_rad.
#[derive(Debug, Clone, Copy, PartialEq, Default)]
pub struct Pose2 {
    pub x_m: f64,
    pub y_m: f64,
    pub yaw_rad: f64,
}

impl Pose2 {
    /// A pose; the yaw is wrapped to (−π, π].
    pub fn new(x_m: f64, y_m: f64, yaw_rad: f64) -> Self {
        Self {
            x_m,
            y_m,
            yaw_rad: wrap_angle(yaw_rad),
        }
    }

    /// The identity transform.
    pub fn identity() -> Self {
        Self::default()
    }

    /// `self ∘ other`: if `self` is `a_from_b` and `other` is `b_from_c`, returns `a_from_c`.
    pub fn compose(&self, other: &Pose2) -> Pose2 {
        let (s, c) = self.yaw_rad.sin_cos();
        Pose2::new(
            self.x_m + c * other.x_m - s * other.y_m,
            self.y_m + s * other.x_m + c * other.y_m,
            self.yaw_rad + other.yaw_rad,
        )
    }

    /// The inverse transform: `a_from_b.inverse()` is `b_from_a`.
    pub fn inverse(&self) -> Pose2 {
        let (s, c) = self.yaw_rad.sin_cos();
        Pose2::new(
            -(c * self.x_m + s * self.y_m),
            -(-s * self.x_m + c * self.y_m),
            -self.yaw_rad,
        )
    }

    /// `self⁻¹ ∘ other`: with `self = world_from_a` and `other = world_from_b`, returns `a_from_b`.
    pub fn between(&self, other: &Pose2) -> Pose2 {
        self.inverse().compose(other)
    }

    /// Maps a point of the child frame into the parent frame.
    pub fn transform_point(&self, x_m: f64, y_m: f64) -> (f64, f64) {
        let (s, c) = self.yaw_rad.sin_cos();
        (self.x_m + c * x_m - s * y_m, self.y_m + s * x_m + c * y_m)
    }

    /// Linear interpolation of translation and shortest-arc interpolation of yaw;
    /// `alpha` = 0 gives `self`, 1 gives `other`.
    pub fn interpolate(&self, other: &Pose2, alpha: f64) -> Pose2 {
        let dyaw = wrap_angle(other.yaw_rad - self.yaw_rad);
        Pose2::new(
            self.x_m + alpha * (other.x_m - self.x_m),
            self.y_m + alpha * (other.y_m - self.y_m),
            self.yaw_rad + alpha * dyaw,
        )
    }

    /// As an array `[x_m, y_m, yaw_rad]`.
    pub fn to_array(&self) -> [f64; 3] {
        [self.x_m, self.y_m, self.yaw_rad]
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn close(a: &Pose2, b: &Pose2) -> bool {
        (a.x_m - b.x_m).abs() < 1e-12
            && (a.y_m - b.y_m).abs() < 1e-12
            && wrap_angle(a.yaw_rad - b.yaw_rad).abs() < 1e-12
    }

    #[test]
    fn wrap_is_half_open() {
        assert!((wrap_angle(PI) - PI).abs() < 1e-15);
        assert!((wrap_angle(-PI) - PI).abs() < 1e-15);
        assert!((wrap_angle(3.0 * TAU + 0.5) - 0.5).abs() < 1e-12);
    }

    #[test]
    fn inverse_and_between() {
        let a = Pose2::new(3.0, -2.0, 0.7);
        let b = Pose2::new(-1.0, 5.0, -2.9);
        assert!(close(&a.compose(&a.inverse()), &Pose2::identity()));
        assert!(close(&a.compose(&a.between(&b)), &b));
    }

    #[test]
    fn transform_point_matches_compose() {
        let a = Pose2::new(1.0, 2.0, PI / 2.0);
        let (x, y) = a.transform_point(1.0, 0.0);
        assert!((x - 1.0).abs() < 1e-12 && (y - 3.0).abs() < 1e-12);
    }
}
