//! Criterion benchmarks: slam (scan matching and the trajectory EKF). Run by `cargo bench`
//! from the workspace root; workloads follow `../shared/bench/WORKLOADS.md`. The image
//! inputs are a Rust port of the workload's scene generator (same statistics; the exact
//! numpy inputs are used by `benches/peers/{phasecorr,rotsearch}.py`, which time k2pi
//! against the peers on identical arrays).
//!
//! `cargo bench -p k2pi-core --bench slam -- --warm-up-time 1 --measurement-time 3`
//! (times are the benchmark thread's CPU time, `benches/thread_cpu.rs`: the machine is shared)
#![allow(clippy::unwrap_used, clippy::expect_used)] // a benchmark with a broken setup should stop, loudly

use std::hint::black_box;

use criterion::{Criterion, criterion_group, criterion_main};

mod thread_cpu;
use thread_cpu::ThreadCpu;
use k2pi_core::Pose2;
use k2pi_core::correlate::{Correlator, CorrelatorConfig, Fft2Plan, RotationSearch};
use k2pi_core::ekf::TrajectoryEkf;
use k2pi_core::fourier_mellin::{FourierMellin, FourierMellinConfig};
use k2pi_core::rng::Rng;
use k2pi_core::wrap_angle;
use realfft::num_complex::Complex32;

/// The workload scene (points one per 300 px², log-normal σ 0.7; W/12 walls; σ 1.2 px
/// blobs, 8×8 support; exponential speckle mean 0.05), content moved by
/// `c + R(θ)(p − c) + t`.
fn scene(w: usize, theta_rad: f64, t: (f64, f64), seed: u64) -> (Vec<f32>, Vec<f32>) {
    let mut rng = Rng::new(seed);
    let (lo, hi) = (-0.15 * w as f64, 1.15 * w as f64);
    let n_pts = ((hi - lo) * (hi - lo) / 300.0).round() as usize;
    let mut pts: Vec<(f64, f64, f64)> = (0..n_pts)
        .map(|_| (rng.uniform_range(lo, hi), rng.uniform_range(lo, hi), (0.7 * rng.normal()).exp()))
        .collect();
    for _ in 0..w / 12 {
        let (sx, sy) = (rng.uniform_range(lo, hi), rng.uniform_range(lo, hi));
        let len = rng.uniform_range(10.0, w as f64 / 5.0);
        let ang = rng.uniform_range(0.0, std::f64::consts::PI);
        let mut s = 0.0;
        while s < len {
            pts.push((sx + s * ang.cos(), sy + s * ang.sin(), 0.5));
            s += 0.7;
        }
    }
    let render = |pts: &[(f64, f64, f64)], rng: &mut Rng| {
        let mut img = vec![0.0f32; w * w];
        for &(x, y, a) in pts {
            let (x0, y0) = (x.floor() as i64 - 3, y.floor() as i64 - 3);
            for yi in y0..y0 + 8 {
                for xi in x0..x0 + 8 {
                    if xi >= 0 && yi >= 0 && (xi as usize) < w && (yi as usize) < w {
                        let d2 = (xi as f64 - x).powi(2) + (yi as f64 - y).powi(2);
                        img[yi as usize * w + xi as usize] += (a * (-d2 / 2.88).exp()) as f32;
                    }
                }
            }
        }
        for v in img.iter_mut() {
            *v += (-0.05 * (1.0 - rng.uniform()).ln()) as f32;
        }
        img
    };
    let a = render(&pts, &mut rng);
    let c = (w as f64 - 1.0) / 2.0;
    let (s, co) = theta_rad.sin_cos();
    let moved: Vec<_> = pts
        .iter()
        .map(|&(x, y, amp)| (c + co * (x - c) - s * (y - c) + t.1, c + s * (x - c) + co * (y - c) + t.0, amp))
        .collect();
    let b = render(&moved, &mut rng);
    (a, b)
}

fn bench_matching(c: &mut Criterion<ThreadCpu>) {
    {
        // The pipeline's images are 256²: the same rotation search at full resolution.
        let w = 256;
        let theta = 3.7f64.to_radians();
        let (a, b) = scene(w, theta, (4.4, -6.2), 20240612);
        let cands: Vec<f64> = (-2..=2).map(|d| (3.5 + 0.5 * d as f64).to_radians()).collect();
        let mut rs = RotationSearch::new(w, w, CorrelatorConfig::default()).unwrap();
        rs.set_reference(&a).unwrap();
        let m = rs.match_image(&b, &cands).unwrap();
        assert!((m.theta_rad - theta).abs() < 0.1f64.to_radians(), "{m:?}");
        c.bench_function("slam/rotsearch_pipeline5/W=256", |bch| bch.iter(|| black_box(rs.match_image(black_box(&b), &cands).unwrap())));
    }
    for w in [512usize, 1024] {
        let (a, b) = scene(w, 0.0, (9.35, -14.62), 20240611);
        let mut plan = Fft2Plan::new(w, w).unwrap();
        let mut spec = vec![Complex32::default(); plan.spectrum_len()];
        let mut buf = a.clone();
        c.bench_function(&format!("slam/rfft2/W={w}"), |bch| {
            bch.iter(|| {
                buf.copy_from_slice(&a);
                plan.forward(&mut buf, &mut spec).unwrap();
                black_box(&spec);
            })
        });
        let mut corr = Correlator::new(w, w, CorrelatorConfig::default()).unwrap();
        corr.set_reference(&a).unwrap();
        let m = corr.match_image(&b).unwrap();
        assert!((m.dy_px - 9.35).abs() < 0.25 && (m.dx_px + 14.62).abs() < 0.25, "{m:?}");
        c.bench_function(&format!("slam/phasecorr/W={w}"), |bch| bch.iter(|| black_box(corr.match_image(black_box(&b)).unwrap())));
        // The fast path for a bounded motion: shifts within ±64 px of a prior 3 px off.
        let m = corr.match_image_near(&b, 12.0, -12.0, 64).unwrap();
        assert!((m.dy_px - 9.35).abs() < 0.25 && (m.dx_px + 14.62).abs() < 0.25, "{m:?}");
        c.bench_function(&format!("slam/phasecorr_near64/W={w}"), |bch| {
            bch.iter(|| black_box(corr.match_image_near(black_box(&b), 12.0, -12.0, 64).unwrap()))
        });

        let theta = 3.7f64.to_radians();
        let (a, b) = scene(w, theta, (4.4, -6.2), 20240612);
        let mut fm = FourierMellin::new(w, w, FourierMellinConfig::for_width(w)).unwrap();
        fm.set_reference(&a).unwrap();
        let m = fm.match_image(&b, 0.0).unwrap();
        assert!((m.theta_rad - theta).abs() < 0.6f64.to_radians(), "{m:?}");
        c.bench_function(&format!("slam/rotsearch_fourier_mellin/W={w}"), |bch| {
            bch.iter(|| black_box(fm.match_image(black_box(&b), 0.0).unwrap()))
        });
        // The pipeline's call: ±1° at 0.5° steps around the prior, refine_steps = 2; at 1024²
        // the angle search on 4×4 block averages (256²) and the translation at full size.
        let cands: Vec<f64> = (-2..=2).map(|d| (3.5 + 0.5 * d as f64).to_radians()).collect();
        let factor = w / 256;
        let mut rs = RotationSearch::with_downsample(w, w, CorrelatorConfig::default(), factor).unwrap();
        rs.set_reference(&a).unwrap();
        let m = rs.match_image(&b, &cands).unwrap();
        assert!((m.theta_rad - theta).abs() < 0.1f64.to_radians() && (m.dy_px - 4.4).abs() < 0.5, "{m:?}");
        c.bench_function(&format!("slam/rotsearch_pipeline5_ds{factor}/W={w}"), |bch| {
            bch.iter(|| black_box(rs.match_image(black_box(&b), &cands).unwrap()))
        });
        if w == 512 {
            let cands: Vec<f64> = (-10..=10).map(|d| (d as f64).to_radians()).collect();
            let mut rs = RotationSearch::new(w, w, CorrelatorConfig::default()).unwrap();
            rs.set_reference(&a).unwrap();
            let mut g = c.benchmark_group("slam/rotsearch_bruteforce");
            g.sample_size(10);
            g.bench_function(format!("W={w}"), |bch| bch.iter(|| black_box(rs.match_image(black_box(&b), &cands).unwrap())));
            g.finish();
        }
    }
}

/// The `ekf_*/k` initial state of WORKLOADS.md (P0 from this crate's Rng: the workload's
/// numpy draw is used by `benches/peers/ekf.py`; the cost does not depend on the values).
fn ekf_filter(k: usize) -> TrajectoryEkf {
    let n = 3 + 3 * k;
    let mut rng = Rng::new(20240611);
    let g: Vec<f64> = (0..n * n).map(|_| rng.normal()).collect();
    let mut p = vec![0.0; n * n];
    for i in 0..n {
        for j in 0..=i {
            let mut s = 0.0;
            for l in 0..n {
                s += g[i * n + l] * g[j * n + l];
            }
            let v = 0.01 * s / n as f64 + if i == j { 1e-4 } else { 0.0 };
            p[i * n + j] = v;
            p[j * n + i] = v;
        }
    }
    let mut x = vec![0.0; n];
    for j in 0..k {
        x[3 + 3 * j] = j as f64;
        x[4 + 3 * j] = 0.3 * (0.2 * j as f64).sin();
        x[5 + 3 * j] = wrap_angle(0.02 * j as f64);
    }
    x[0] = k as f64 + 0.1;
    x[1] = 0.3 * (0.2 * k as f64).sin();
    x[2] = wrap_angle(0.02 * k as f64);
    TrajectoryEkf::from_state(&x, &p).unwrap()
}

fn bench_ekf(c: &mut Criterion<ThreadCpu>) {
    let q = [[0.05f64.powi(2), 0.0, 0.0], [0.0, 0.05f64.powi(2), 0.0], [0.0, 0.0, 0.5f64.to_radians().powi(2)]];
    let r = [[0.01, 0.0, 0.0], [0.0, 0.01, 0.0], [0.0, 0.0, 0.5f64.to_radians().powi(2)]];
    let u = Pose2 { x_m: 1.0, y_m: 0.0, yaw_rad: 0.02 };
    for k in [10usize, 100, 300] {
        let f0 = ekf_filter(k);
        let zs = f0.predicted_measurement(k - 1).unwrap();
        let z_seq = Pose2 { x_m: zs.x_m + 0.05, y_m: zs.y_m - 0.02, yaw_rad: zs.yaw_rad + 0.003 };
        let zl = f0.predicted_measurement(0).unwrap();
        let z_loop = Pose2 { x_m: zl.x_m - 0.08, y_m: zl.y_m + 0.04, yaw_rad: zl.yaw_rad - 0.004 };
        let mut f = f0.clone();
        f.gate_mahalanobis2 = f64::INFINITY; // a live filter keeps drifting from z; always apply
        c.bench_function(&format!("slam/ekf_predict/k={k}"), |b| b.iter(|| f.predict(u, q).unwrap()));
        let mut f = f0.clone();
        f.gate_mahalanobis2 = f64::INFINITY;
        c.bench_function(&format!("slam/ekf_update/k={k}"), |b| b.iter(|| black_box(f.update_relative(k - 1, z_seq, r).unwrap())));
        let mut f = f0.clone();
        f.gate_mahalanobis2 = f64::INFINITY;
        c.bench_function(&format!("slam/ekf_step/k={k}"), |b| {
            b.iter(|| {
                f.predict(u, q).unwrap();
                f.update_relative(k - 1, z_seq, r).unwrap();
                black_box(f.update_relative(0, z_loop, r).unwrap())
            })
        });
    }
}

criterion_group! {
    name = benches;
    config = Criterion::default().with_measurement(ThreadCpu);
    targets = bench_matching, bench_ekf
}
criterion_main!(benches);
