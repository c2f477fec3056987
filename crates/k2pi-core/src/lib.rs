//! k2pi-core: the pure-Rust core of k2pi (no Python here).
//!
//! The chain, one module per concept:
//! beat samples → [`range`] (windowed FFT per ramp, [`window`]) → [`detect`] (CFAR, ramp
//! pairing) · [`sim`] (the K2Pi sensor and drive simulator) · [`scan`] → [`polar2cart`] →
//! [`dead_reckoning`] → [`integrate`] (speckle reduction) → [`correlate`] /
//! [`fourier_mellin`] (scan matching) → [`ekf`] (trajectory-oriented EKF, paper eq. 5) →
//! [`mosaic`] (the global map).
//! Shared: [`config`], [`pose`], [`error`], [`physics`], [`rng`], [`simd`] (runtime CPU dispatch).

pub mod config;
pub mod error;
pub mod physics;
pub mod pose;
pub mod rng;
pub mod simd;

pub mod detect;
pub mod range;
pub mod window;

pub mod sim;

pub mod dead_reckoning;
pub mod integrate;
pub mod polar2cart;
pub mod scan;
pub mod image_stage;

pub mod correlate;
pub mod fft2;
pub mod ekf;
pub mod fourier_mellin;
pub mod mosaic;

pub use config::{RadarConfig, Receiver};
pub use error::{K2piError, Result};
pub use pose::{Pose2, wrap_angle};
