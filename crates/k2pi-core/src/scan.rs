//! One polar radar scan (a PPI: azimuth × range), whatever made it.
//!
//! Conventions (fixed here):
//! - Row `a` of `power` is one azimuth; column `g` is one range bin; row-major
//!   `power[a * bins + g]`, float32 (dB for K2Pi spectra; raw sensor units for real data —
//!   the Python metadata says which).
//! - `azimuth_rad[a]` is the antenna angle counter-clockwise from the vehicle x axis
//!   (forward), radians. Loaders convert each dataset's own convention once, at load time.
//! - `t_s[a]` is the time of azimuth `a` (seconds since the start of the run); it never goes
//!   backwards within a scan.
//! - `range_m[g]` is the range of the centre of bin `g`; it is uniformly spaced and increasing.
//! - The azimuths of a scan are *cyclically monotonic*: every step between consecutive rows
//!   turns the same way (CCW or CW), and together they cover less than one turn. Steps may be
//!   uneven (a missing azimuth is a larger step); see [`AzimuthLayout`].

use crate::error::{K2piError, Result, check_finite_f32, check_finite_f64};
use crate::pose::wrap_angle;
use std::f64::consts::TAU;

/// The angular layout of a scan's rows, derived once from `azimuth_rad`.
#[derive(Debug, Clone, PartialEq)]
pub struct AzimuthLayout {
    /// +1 if the rows turn counter-clockwise, −1 if clockwise (Navtech sensors spin clockwise).
    pub direction: f64,
    /// Unwrapped angle of each row from row 0, along `direction`: 0 = u[0] < u[1] < … < 2π.
    pub unwrapped_rad: Vec<f64>,
    /// The median step between rows (rad, positive).
    pub median_step_rad: f64,
}

impl AzimuthLayout {
    /// Checks that `azimuth_rad` is cyclically monotonic and returns its layout.
    pub fn new(azimuth_rad: &[f64]) -> Result<Self> {
        let n = azimuth_rad.len();
        if n < 2 {
            return Err(K2piError::shape("azimuth_rad", "at least 2 azimuths", format!("{n}")));
        }
        check_finite_f64("azimuth_rad", azimuth_rad)?;
        let steps: Vec<f64> = azimuth_rad
            .windows(2)
            .map(|w| wrap_angle(w[1] - w[0]))
            .collect();
        let direction = if steps[0] > 0.0 { 1.0 } else { -1.0 };
        for (i, s) in steps.iter().enumerate() {
            if *s * direction <= 0.0 {
                return Err(K2piError::invalid(
                    "azimuth_rad",
                    format!(
                        "azimuths must turn one way (cyclically monotonic); step {i}→{} is {:.6} rad while step 0→1 is {:.6} rad",
                        i + 1,
                        s,
                        steps[0]
                    ),
                ));
            }
        }
        let mut unwrapped = Vec::with_capacity(n);
        let mut u = 0.0;
        unwrapped.push(0.0);
        for s in &steps {
            u += s.abs();
            unwrapped.push(u);
        }
        if u >= TAU {
            return Err(K2piError::invalid(
                "azimuth_rad",
                format!("azimuths cover {:.4} rad, more than one turn", u),
            ));
        }
        let mut abs_steps: Vec<f64> = steps.iter().map(|s| s.abs()).collect();
        abs_steps.sort_by(f64::total_cmp);
        let median_step_rad = abs_steps[abs_steps.len() / 2];
        Ok(Self {
            direction,
            unwrapped_rad: unwrapped,
            median_step_rad,
        })
    }
}

/// A uniformly spaced, increasing range axis: bin `g` has its centre at `first_m + g·step_m`.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct RangeAxis {
    pub first_m: f64,
    pub step_m: f64,
    pub bins: usize,
}

impl RangeAxis {
    /// Checks that `range_m` is uniformly spaced (to 1e-6 of a step) and increasing.
    pub fn from_samples(range_m: &[f64]) -> Result<Self> {
        let bins = range_m.len();
        if bins < 2 {
            return Err(K2piError::shape("range_m", "at least 2 bins", format!("{bins}")));
        }
        check_finite_f64("range_m", range_m)?;
        let step = (range_m[bins - 1] - range_m[0]) / (bins - 1) as f64;
        if step <= 0.0 {
            return Err(K2piError::invalid("range_m", "must be increasing"));
        }
        for (g, r) in range_m.iter().enumerate() {
            let expect = range_m[0] + g as f64 * step;
            if (r - expect).abs() > 1e-6 * step.max(1e-9) + 1e-9 {
                return Err(K2piError::invalid(
                    "range_m",
                    format!("must be uniformly spaced; bin {g} is {r} m, expected {expect} m"),
                ));
            }
        }
        Ok(Self {
            first_m: range_m[0],
            step_m: step,
            bins,
        })
    }

    /// The range of bin `g` (m).
    pub fn range_m(&self, g: usize) -> f64 {
        self.first_m + g as f64 * self.step_m
    }
}

/// One revolution (or part of one) of polar radar data. See the module docs for conventions.
#[derive(Debug, Clone, PartialEq)]
pub struct PolarScan {
    pub t_s: Vec<f64>,
    pub azimuth_rad: Vec<f64>,
    pub range: RangeAxis,
    /// Row-major (azimuths, bins).
    pub power: Vec<f32>,
}

/// Checks that `t_s` is finite and never goes backwards.
pub fn check_times(what: &str, t_s: &[f64]) -> Result<()> {
    check_finite_f64(what, t_s)?;
    for (i, w) in t_s.windows(2).enumerate() {
        if w[1] < w[0] {
            return Err(K2piError::Time {
                what: what.to_string(),
                message: format!(
                    "timestamps go backwards at index {}: {} s after {} s",
                    i + 1,
                    w[1],
                    w[0]
                ),
            });
        }
    }
    Ok(())
}

impl PolarScan {
    /// Validates and builds a scan. `power` is row-major (azimuths, bins), finite.
    pub fn new(t_s: Vec<f64>, azimuth_rad: Vec<f64>, range_m: &[f64], power: Vec<f32>) -> Result<Self> {
        let n = azimuth_rad.len();
        AzimuthLayout::new(&azimuth_rad)?;
        if t_s.len() != n {
            return Err(K2piError::shape("t_s", format!("({n},) like azimuth_rad"), format!("({},)", t_s.len())));
        }
        check_times("t_s", &t_s)?;
        let range = RangeAxis::from_samples(range_m)?;
        if power.len() != n * range.bins {
            return Err(K2piError::shape(
                "power",
                format!("({n}, {}) = {} values", range.bins, n * range.bins),
                format!("{} values", power.len()),
            ));
        }
        check_finite_f32("power", &power)?;
        Ok(Self {
            t_s,
            azimuth_rad,
            range,
            power,
        })
    }

    /// Number of azimuth rows.
    pub fn azimuths(&self) -> usize {
        self.azimuth_rad.len()
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn layout_ccw_and_cw() {
        let ccw: Vec<f64> = (0..360).map(|a| (a as f64).to_radians()).collect();
        let l = AzimuthLayout::new(&ccw).unwrap();
        assert_eq!(l.direction, 1.0);
        assert!((l.unwrapped_rad[359] - 359f64.to_radians()).abs() < 1e-12);
        let cw: Vec<f64> = (0..400).map(|a| wrap_angle(-(a as f64) * TAU / 400.0 + 0.3)).collect();
        let l = AzimuthLayout::new(&cw).unwrap();
        assert_eq!(l.direction, -1.0);
        assert!((l.median_step_rad - TAU / 400.0).abs() < 1e-12);
    }

    #[test]
    fn layout_rejects_reversal_and_overlap() {
        let mut az: Vec<f64> = (0..10).map(|a| a as f64 * 0.1).collect();
        az[5] = 0.35;
        assert!(matches!(AzimuthLayout::new(&az), Err(K2piError::Invalid { .. })));
        let over: Vec<f64> = (0..400).map(|a| a as f64 * TAU / 360.0).map(wrap_angle).collect();
        assert!(AzimuthLayout::new(&over).is_err());
    }

    #[test]
    fn scan_validation() {
        let az: Vec<f64> = (0..4).map(|a| a as f64 * 0.5).collect();
        let r = [3.0, 3.5, 4.0];
        assert!(PolarScan::new(vec![0.0, 0.1, 0.2, 0.3], az.clone(), &r, vec![0.0; 12]).is_ok());
        assert!(matches!(
            PolarScan::new(vec![0.0, 0.1, 0.05, 0.3], az.clone(), &r, vec![0.0; 12]),
            Err(K2piError::Time { .. })
        ));
        assert!(matches!(
            PolarScan::new(vec![0.0, 0.1, 0.2, 0.3], az.clone(), &r, vec![0.0; 11]),
            Err(K2piError::Shape { .. })
        ));
        assert!(PolarScan::new(vec![0.0, 0.1, 0.2, 0.3], az, &[3.0, 3.5, 4.5], vec![0.0; 12]).is_err());
    }
}
