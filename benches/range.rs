//! Criterion benchmarks: range processing. Run by `cargo bench` from the workspace root
//! (e.g. `cargo bench --bench range -- --warm-up-time 1 --measurement-time 3`).
//!
//! - `range/revolution_i16/real`: one K2Pi revolution, 360 azimuths × 2 ramps × 512 int16
//!   samples, Hann, mean removal, power dB, gate 3–100 m, the two ramps averaged without
//!   velocities (two real FFTs per azimuth).
//! - `range/revolution_i16/doppler`: the same with the per-azimuth stationary radial velocity
//!   of a vehicle at 15 km/h (each ramp shifted by ∓f_D: two complex FFTs per azimuth).
//! - `range/detect_revolution`: CFAR + refinement + pairing of a revolution with one target
//!   per azimuth.
//! - `range_fft/N=1024`: the WORKLOADS.md workload (360 × 1024 float32 single ramps, periodic
//!   Hann, power dB, gate lo=12..hi=401) through `RangeProcessor::process_ramps`.
#![allow(clippy::unwrap_used, clippy::expect_used)] // a benchmark with a broken setup should stop, loudly

use criterion::{Criterion, criterion_group, criterion_main};
use k2pi_core::RadarConfig;
use k2pi_core::detect::{CfarConfig, DetectScratch, Detector, PairingConfig};
use k2pi_core::range::{Beats, RangeOptions, RangeProcessor};
use k2pi_core::rng::Rng;
use std::f64::consts::TAU;
use std::hint::black_box;

/// A revolution of beats: one target per azimuth (5–95 m), noise 1.5 LSB, int16.
fn revolution_i16(cfg: &RadarConfig, v_s: &[f64]) -> Vec<i16> {
    let n = cfg.samples_per_ramp;
    let mut rng = Rng::new(1);
    let mut x = vec![0i16; 360 * 2 * n];
    for a in 0..360 {
        let r = rng.uniform_range(5.0, 95.0);
        let f_r = r * cfg.beat_hz_per_m();
        let f_d = v_s[a] * cfg.doppler_hz_per_mps();
        for ramp in 0..2 {
            let f = if ramp == 0 { f_r + f_d } else { f_r - f_d };
            let ph = rng.uniform() * TAU;
            for i in 0..n {
                let t = i as f64 / cfg.sample_rate_hz;
                let v = 200.0 * (TAU * f * t + ph).cos() + 1.5 * rng.normal();
                x[(2 * a + ramp) * n + i] = v.round() as i16;
            }
        }
    }
    x
}

fn k2pi_revolution(c: &mut Criterion) {
    let cfg = RadarConfig::k2pi();
    let rp = RangeProcessor::new(&cfg, RangeOptions::default()).expect("plan");
    let mut s = rp.make_scratch();
    let v_s: Vec<f64> = (0..360).map(|a| -(15.0 / 3.6) * (a as f64).to_radians().cos()).collect();
    let x = revolution_i16(&cfg, &v_s);
    let mut out = vec![0f32; 360 * rp.bins()];
    c.bench_function("range/revolution_i16/real", |b| {
        b.iter(|| rp.process(Beats::I16(black_box(&x)), 360, None, &mut out, &mut s))
    });
    c.bench_function("range/revolution_i16/doppler", |b| {
        b.iter(|| rp.process(Beats::I16(black_box(&x)), 360, Some(&v_s), &mut out, &mut s))
    });
    let det = Detector::new(CfarConfig::default(), PairingConfig::default()).expect("detector");
    let mut ds = DetectScratch::default();
    let mut targets = Vec::new();
    c.bench_function("range/detect_revolution", |b| {
        b.iter(|| det.detect(&rp, Beats::I16(black_box(&x)), 360, Some(&v_s), &mut targets, &mut s, &mut ds))
    });
}

/// The WORKLOADS `range_fft/N` geometry: N/2 bins over 128 m (dr = 256/N m), gate 3–100 m.
/// Realised as fs = N kHz (Tobs = 1 ms) and a slope giving 1000·N/256 Hz per metre.
pub fn workload_config(n: usize) -> RadarConfig {
    let mut cfg = RadarConfig::k2pi();
    cfg.samples_per_ramp = n;
    cfg.sample_rate_hz = n as f64 * 1000.0;
    let hz_per_m = 1000.0 * n as f64 / 256.0;
    cfg.sweep_bandwidth_hz = hz_per_m * k2pi_core::physics::SPEED_OF_LIGHT_MPS / 2.0 * cfg.ramp_duration_s;
    cfg
}

fn workload_input(n: usize) -> Vec<f32> {
    // Statistically like WORKLOADS (400 reflectors, U(20, 600) LSB, Gaussian beam σ = 0.75°,
    // 2048 LSB offset, N(0, 6) noise, int16 values); the timing does not depend on content.
    let mut rng = Rng::new(20240611);
    let mut x = vec![0f32; 360 * n];
    let dr = 256.0 / n as f64;
    for _ in 0..400 {
        let r = rng.uniform_range(3.0, 100.0);
        let az = rng.uniform_range(0.0, 360.0);
        let amp = rng.uniform_range(20.0, 600.0);
        let ph = rng.uniform() * TAU;
        for da in -2i32..=2 {
            let a = (az.round() as i32 + da).rem_euclid(360) as usize;
            let g = (-0.5 * ((a as f64 - az) / 0.75).powi(2)).exp();
            for i in 0..n {
                x[a * n + i] += (amp * g * (TAU * r / dr * i as f64 / n as f64 + ph).cos()) as f32;
            }
        }
    }
    for v in x.iter_mut() {
        *v = (*v as f64 + 2048.0 + 6.0 * rng.normal()).round() as f32;
    }
    x
}

fn range_fft_workload(c: &mut Criterion) {
    {
        let n = 1024usize;
        let cfg = workload_config(n);
        let rp = RangeProcessor::new(&cfg, RangeOptions::default()).expect("plan");
        assert_eq!((rp.gate_lo(), rp.gate_hi()), (12, 401));
        let mut s = rp.make_scratch();
        let x = workload_input(n);
        let mut out = vec![0f32; 360 * rp.bins()];
        c.bench_function(&format!("range_fft/N={n}"), |b| {
            b.iter(|| rp.process_ramps(Beats::F32(black_box(&x)), 360, &mut out, &mut s))
        });
    }
}

criterion_group!(benches, k2pi_revolution, range_fft_workload);
criterion_main!(benches);
