//! The matching and EKF kernels run compiled for every instruction-set level the CPU has
//! (`k2pi_core::simd::dispatch`): their results must be the same bit for bit on every level.
//! Each case runs once capped at `SimdLevel::Baseline` and once at every higher level up to
//! `SimdLevel::detected()`, on a simulated scan pair (the park scenario, the pipeline's 256²
//! integrated images with their empty NaN cells) and a live EKF, and compares `to_bits()`.
//! (On a CPU without AVX2 only the baseline runs: the test then checks nothing new, and says
//! so on stderr.)

#![allow(clippy::expect_used)] // a test: a failed call is a failed test

use k2pi_core::correlate::{CorrelationMode, Correlator, CorrelatorConfig, RigidMatch, RotationSearch, TranslationMatch, rotate_bilinear};
use k2pi_core::ekf::TrajectoryEkf;
use k2pi_core::fourier_mellin::{FourierMellin, FourierMellinConfig};
use k2pi_core::fft2::Fft2Plan;
use k2pi_core::image_stage::{ImageStage, ImageStageConfig, ScanImage, row_times};
use k2pi_core::range::{Beats, RangeOptions, RangeProcessor};
use k2pi_core::rng::Rng;
use k2pi_core::sim::{Simulator, scenario::Scenario};
use k2pi_core::simd::{SimdLevel, with_max_level};
use k2pi_core::{Pose2, RadarConfig};
use realfft::num_complex::Complex32;

const W: usize = 256;
const CELL_M: f64 = 0.8;

/// The levels above baseline this CPU can run.
fn higher_levels() -> Vec<SimdLevel> {
    let levels: Vec<SimdLevel> = SimdLevel::ALL.into_iter().filter(|&l| l > SimdLevel::Baseline && l <= SimdLevel::detected()).collect();
    if levels.is_empty() {
        eprintln!("simd_levels_slam: this CPU has no level above baseline; nothing to compare");
    }
    levels
}

/// Runs `f` capped at baseline and at every higher level; asserts the same bits.
fn same_bits_on_every_level(what: &str, f: impl Fn() -> Vec<u64>) {
    let reference = with_max_level(SimdLevel::Baseline, &f);
    assert!(!reference.is_empty(), "{what}: nothing compared");
    for level in higher_levels() {
        let got = with_max_level(level, &f);
        assert_eq!(got.len(), reference.len(), "{what}: level {level} returned a different length");
        if let Some(i) = got.iter().zip(&reference).position(|(a, b)| a != b) {
            panic!("{what}: level {level} differs from baseline at value {i}: {:#x} vs {:#x}", got[i], reference[i]);
        }
    }
}

fn bits_f32(v: &[f32]) -> impl Iterator<Item = u64> + '_ {
    v.iter().map(|x| x.to_bits() as u64)
}

fn translation_bits(m: &TranslationMatch) -> Vec<u64> {
    let mut v = vec![m.dy_px, m.dx_px, m.peak, m.psr, m.cross_at_peak, m.residual_var, m.accepted as u8 as f64];
    v.extend(m.information.iter().flatten());
    v.extend(m.covariance_px2.iter().flatten());
    v.into_iter().map(f64::to_bits).collect()
}

fn rigid_bits(m: &RigidMatch) -> Vec<u64> {
    let mut v = vec![m.theta_rad, m.dy_px, m.dx_px, m.psr, m.accepted as u8 as f64];
    v.extend(m.covariance.iter().flatten());
    v.into_iter().map(f64::to_bits).collect()
}

/// Two integrated 256² images of the park drive (revolutions 0–2 and 4–6, true poses, the
/// pipeline's imaging defaults), the second drawn in a frame rotated by 1.3° more: the content
/// has moved by a few metres and rotated. Empty cells are NaN.
fn scan_pair() -> (Vec<f32>, Vec<f32>) {
    let cfg = RadarConfig::k2pi();
    let mut sim = Simulator::new(Scenario::builtin("park").expect("park"), 1, cfg.clone()).expect("simulator");
    let rp = RangeProcessor::new(&cfg, RangeOptions::default()).expect("range plan");
    let mut scratch = rp.make_scratch();
    let n_az = cfg.azimuths_per_revolution;
    let mut power = vec![0.0f32; n_az * rp.bins()];
    let mut sc = ImageStageConfig::new(n_az);
    sc.width = W;
    sc.cell_m = CELL_M;
    sc.height_difference_m = cfg.mount_height_m - 1.5;
    let mut stage = ImageStage::new(&rp.range_axis_m(), sc).expect("image stage");
    let mount = Pose2::new(cfg.mount_x_m, cfg.mount_y_m, 0.0);
    let mut t_rows = vec![0.0; n_az];
    let mut scans: Vec<ScanImage> = Vec::new();
    let mut ends: Vec<Pose2> = Vec::new();
    for k in 0..7 {
        let rev = sim.next_revolution().expect("revolution");
        if k == 3 {
            continue;
        }
        let v_r: Vec<f64> = rev.encoder_angle_rad.iter().map(|a| -a.cos()).collect();
        rp.process(Beats::I16(&rev.beats), rev.azimuths(), Some(&v_r), &mut power, &mut scratch).expect("range");
        row_times(&rev.t_s, &rev.encoder_angle_rad, &mut t_rows).expect("row times");
        let rows: Vec<Pose2> = rev.true_pose.iter().map(|p| p.compose(&mount)).collect();
        let mut scan = ScanImage::new(W);
        stage.scan_image_into(&rev.encoder_angle_rad, &power, rows[n_az / 2], &rows, &mut scan).expect("scan image");
        scans.push(scan);
        ends.push(*rev.true_pose.last().expect("poses"));
    }
    let mut image = |scans: &[ScanImage], end: Pose2, extra_yaw: f64| {
        let mut out = vec![0.0f32; W * W];
        let image_from_world = Pose2::new(0.0, 0.0, end.yaw_rad + extra_yaw).compose(&end.inverse());
        let refs: Vec<&ScanImage> = scans.iter().collect();
        stage.integrate_into(&refs, image_from_world, &mut out).expect("integrate");
        out
    };
    let a = image(&scans[0..3], ends[2], 0.0);
    let b = image(&scans[3..6], ends[5], 1.3f64.to_radians());
    (a, b)
}

#[test]
fn matching_is_bit_identical_on_every_level() {
    let (a, b) = scan_pair();
    let empty = a.iter().filter(|v| v.is_nan()).count();
    assert!(empty > W * W / 20 && empty < W * W * 9 / 10, "the images should have empty cells ({empty} of {})", W * W);

    // The 2-D FFT on its own (forward and inverse).
    same_bits_on_every_level("fft2", || {
        let mut plan = Fft2Plan::new(W, W).expect("plan");
        let mut spec = vec![Complex32::default(); plan.spectrum_len()];
        let mut img: Vec<f32> = a.iter().map(|v| if v.is_nan() { 0.0 } else { *v }).collect();
        plan.forward(&mut img, &mut spec).expect("forward");
        let mut out: Vec<u64> = spec.iter().flat_map(|c| [c.re.to_bits() as u64, c.im.to_bits() as u64]).collect();
        let mut back = vec![0.0f32; W * W];
        plan.inverse(&mut spec, &mut back).expect("inverse");
        out.extend(bits_f32(&back));
        out
    });

    // Full and windowed matches, both modes, with and without the window; the surfaces too.
    for mode in [CorrelationMode::Phase, CorrelationMode::Cross] {
        for window in [true, false] {
            same_bits_on_every_level(&format!("correlator {mode:?} window={window}"), || {
                let mut c = Correlator::new(W, W, CorrelatorConfig { mode, window, ..Default::default() }).expect("correlator");
                c.set_reference(&a).expect("reference");
                let full = c.match_image(&b).expect("match");
                let mut out = translation_bits(&full);
                out.extend(bits_f32(c.surface()));
                let near = c.match_image_near(&b, full.dy_px + 2.4, full.dx_px - 1.7, 6).expect("near");
                out.extend(translation_bits(&near));
                out.extend(bits_f32(c.surface()));
                c.promote_current().expect("promote");
                out.extend(translation_bits(&c.match_image(&a).expect("match back")));
                out
            });
        }
    }

    // The bilinear rotation (the fused and the stand-alone paths share its taps).
    same_bits_on_every_level("rotate_bilinear", || {
        let mut out = Vec::new();
        let mut dst = vec![0.0f32; W * W];
        for th in [0.0f64, 0.004, -0.02, 0.3, -2.0] {
            rotate_bilinear(&b, W, W, th, &mut dst).expect("rotate");
            out.extend(bits_f32(&dst));
        }
        out
    });

    // (The second image's content is rotated by −1.3° in the search's convention.)
    // The rotation search: full resolution, block-averaged (fused derotation, the joint Newton
    // step and its rotation terms), and the cross-correlation score.
    let cands: Vec<f64> = (-2..=2).map(|d| (-1.3 + 0.5 * d as f64).to_radians()).collect();
    for (factor, mode) in [(1usize, CorrelationMode::Phase), (2, CorrelationMode::Phase), (4, CorrelationMode::Phase), (1, CorrelationMode::Cross)] {
        same_bits_on_every_level(&format!("rotation search f={factor} {mode:?}"), || {
            let cfg = CorrelatorConfig { mode, ..Default::default() };
            let mut rs = RotationSearch::with_downsample(W, W, cfg, factor).expect("search");
            rs.set_reference(&a).expect("reference");
            let m = rs.match_image(&b, &cands).expect("match");
            let mut out = rigid_bits(&m);
            rs.rotation_newton = !rs.rotation_newton;
            out.extend(rigid_bits(&rs.match_image(&b, &cands).expect("match")));
            out
        });
    }

    // Fourier–Mellin (log-polar magnitudes, the angle correlation, derotation, translation).
    same_bits_on_every_level("fourier_mellin", || {
        let mut out = Vec::new();
        for f in [1usize, 2] {
            let mut cfg = FourierMellinConfig::for_width(W);
            cfg.downsample = f;
            cfg.n_radii = W / f / 2;
            let mut fm = FourierMellin::new(W, W, cfg).expect("fourier-mellin");
            fm.set_reference(&a).expect("reference");
            out.extend(rigid_bits(&fm.match_image(&b, 0.0).expect("match")));
        }
        out
    });
}

/// A live filter with `k` frames (state 3 + 3k), built by predicting and augmenting.
fn filter(k: usize, rng: &mut Rng) -> TrajectoryEkf {
    let q = [[0.05f64.powi(2), 0.0, 0.0], [0.0, 0.05f64.powi(2), 0.0], [0.0, 0.0, 0.5f64.to_radians().powi(2)]];
    let mut f = TrajectoryEkf::new(Pose2::new(1.0, -2.0, 0.3), [[0.01, 0.0, 0.0], [0.0, 0.01, 0.0], [0.0, 0.0, 1e-4]]).expect("ekf");
    for _ in 0..k {
        f.augment();
        let u = Pose2::new(1.0 + 0.1 * rng.normal(), 0.05 * rng.normal(), 0.02 * rng.normal());
        f.predict(u, q).expect("predict");
    }
    f
}

#[test]
fn ekf_is_bit_identical_on_every_level() {
    // Odd and even state sizes (the downdate's 4-column blocks and its remainder).
    for k in [1usize, 2, 37, 300] {
        same_bits_on_every_level(&format!("ekf k={k}"), || {
            let mut rng = Rng::new(7 + k as u64);
            let mut f = filter(k, &mut rng);
            let q = [[0.05f64.powi(2), 0.0, 0.0], [0.0, 0.05f64.powi(2), 0.0], [0.0, 0.0, 0.5f64.to_radians().powi(2)]];
            let r = [[0.01, 0.002, 0.0], [0.002, 0.01, 0.0], [0.0, 0.0, 0.5f64.to_radians().powi(2)]];
            let mut out = Vec::new();
            for step in 0..3 {
                f.predict(Pose2::new(1.0, 0.01 * step as f64, 0.02), q).expect("predict");
                for j in [k - 1, 0] {
                    let z = f.predicted_measurement(j).expect("h");
                    let z = Pose2::new(z.x_m + 0.05 * rng.normal(), z.y_m + 0.05 * rng.normal(), z.yaw_rad + 0.003 * rng.normal());
                    let o = f.update_relative(j, z, r).expect("update");
                    out.extend([o.mahalanobis2, o.accepted as u8 as f64].map(f64::to_bits));
                }
                let o = f.update_heading(f.vehicle_pose().yaw_rad + 0.004, 1e-4).expect("heading");
                out.push(o.mahalanobis2.to_bits());
            }
            out.extend(f.state().iter().map(|v| v.to_bits()));
            out.extend(f.covariance().iter().map(|v| v.to_bits()));
            out
        });
    }
}
