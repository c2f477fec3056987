//! The imaging kernels that run through `k2pi_core::simd::dispatch` give the same bits at
//! `SimdLevel::Baseline` (SSE2) as at the level this CPU has (AVX2 / AVX-512): scan images,
//! the integration of scan images (run path, gather path, exact and decimated high-pass,
//! ring normalisation), the sliding window of scan images (push, push_at), the Cartesian
//! plans (symmetric and general tables: apply, dB → linear, accumulate) and the integrators
//! of polar scans.
//!
//! Inputs are real: revolutions of the simulated `park` drive, range-processed, placed with
//! their true per-azimuth poses; with a wedge of missing azimuths, NaN bins (empty cells)
//! and yaw corrections, so that the empty-cell, edge and wrap paths all run.

#![allow(clippy::expect_used, clippy::unwrap_used)] // a test: a failed call is a failed test

use k2pi_core::Pose2;
use k2pi_core::image_stage::{ImageStage, ImageStageConfig, ScanImage, SlidingScanIntegrator, row_times};
use k2pi_core::integrate::{PowerScale, SlidingIntegrator, SpatialIntegrator};
use k2pi_core::polar2cart::{CartesianGrid, CartesianPlan, ImageFrame, PolarGeometry};
use k2pi_core::range::{Beats, RangeOptions, RangeProcessor};
use k2pi_core::sim::Simulator;
use k2pi_core::simd::{SimdLevel, with_max_level};
use std::sync::OnceLock;

/// One range-processed revolution: measured azimuths, power dB (rows × bins), the radar's
/// pose at each output row's time and at mid time.
struct Rev {
    azimuth_rad: Vec<f64>,
    power_db: Vec<f32>,
    rows: Vec<Pose2>,
    mid: Pose2,
}

struct Data {
    range_m: Vec<f64>,
    azimuths: usize,
    revs: Vec<Rev>,
}

/// Four revolutions of `park` (seed 5): revolution 1 loses a 20° wedge of azimuths, every
/// revolution has scattered NaN bins (≈ 1 %) and revolution 2 one whole NaN row.
fn data() -> &'static Data {
    static DATA: OnceLock<Data> = OnceLock::new();
    DATA.get_or_init(|| {
        let mut sim = Simulator::builtin("park", 5).expect("simulator");
        let cfg = sim.config().clone();
        let rp = RangeProcessor::new(&cfg, RangeOptions::default()).expect("range plan");
        let bins = rp.bins();
        let n = cfg.azimuths_per_revolution;
        let mut scratch = rp.make_scratch();
        let mount = Pose2::new(cfg.mount_x_m, cfg.mount_y_m, 0.0);
        let mut revs = Vec::new();
        for k in 0..4 {
            let rev = sim.next_revolution().expect("revolution");
            let m = rev.azimuths();
            let v_r: Vec<f64> = rev.encoder_angle_rad.iter().map(|a| -3.0 * a.cos()).collect();
            let mut power = vec![0.0f32; m * bins];
            rp.process(Beats::I16(&rev.beats), m, Some(&v_r), &mut power, &mut scratch).expect("range");
            let mut t_rows = vec![0.0; n];
            let t_mid = row_times(&rev.t_s, &rev.encoder_angle_rad, &mut t_rows).expect("row times");
            // The true pose at a time: linear between the azimuths' poses.
            let at = |t: f64| {
                let i = rev.t_s.partition_point(|&s| s <= t).clamp(1, m - 1);
                let (t0, t1) = (rev.t_s[i - 1], rev.t_s[i]);
                let f = ((t - t0) / (t1 - t0)).clamp(0.0, 1.0);
                let (a, b) = (rev.true_pose[i - 1], rev.true_pose[i]);
                Pose2::new(a.x_m + f * (b.x_m - a.x_m), a.y_m + f * (b.y_m - a.y_m), a.yaw_rad + f * (b.yaw_rad - a.yaw_rad)).compose(&mount)
            };
            let rows: Vec<Pose2> = t_rows.iter().map(|&t| at(t)).collect();
            let keep: Vec<usize> = (0..m).filter(|&a| k != 1 || !(100..120).contains(&a)).collect();
            let azimuth_rad: Vec<f64> = keep.iter().map(|&a| rev.encoder_angle_rad[a]).collect();
            let mut power_db: Vec<f32> = keep.iter().flat_map(|&a| power[a * bins..(a + 1) * bins].iter().copied()).collect();
            for (i, p) in power_db.iter_mut().enumerate() {
                if (i * 7919 + k * 31) % 97 == 0 {
                    *p = f32::NAN;
                }
            }
            if k == 2 {
                power_db[200 * bins..201 * bins].fill(f32::NAN);
            }
            revs.push(Rev { azimuth_rad, power_db, rows, mid: at(t_mid) });
        }
        Data { range_m: rp.range_axis_m().to_vec(), azimuths: n, revs }
    })
}

fn same_bits(what: &str, a: &[f32], b: &[f32]) {
    assert_eq!(a.len(), b.len(), "{what}: lengths");
    if let Some(k) = a.iter().zip(b).position(|(x, y)| x.to_bits() != y.to_bits()) {
        panic!("{what}: cell {k} is {} ({:#x}) at baseline, {} ({:#x}) at {}", a[k], a[k].to_bits(), b[k], b[k].to_bits(), SimdLevel::detected());
    }
}

/// Runs `f` at the baseline level and at the detected one.
fn both<R>(f: impl Fn() -> R) -> (R, R) {
    (with_max_level(SimdLevel::Baseline, &f), with_max_level(SimdLevel::detected(), &f))
}

/// A change to the stage's default configuration.
type Tweak = dyn Fn(&mut ImageStageConfig);

fn stage(cfg: impl FnOnce(&mut ImageStageConfig)) -> ImageStage {
    let d = data();
    let mut c = ImageStageConfig::new(d.azimuths);
    c.width = 512;
    c.cell_m = 0.4;
    c.height_difference_m = 1.5;
    cfg(&mut c);
    ImageStage::new(&d.range_m, c).expect("image stage")
}

fn scan_images(stage: &mut ImageStage) -> Vec<ScanImage> {
    let w = stage.config().width;
    data()
        .revs
        .iter()
        .map(|r| {
            let mut img = ScanImage::new(w);
            stage.scan_image_into(&r.azimuth_rad, &r.power_db, r.mid, &r.rows, &mut img).expect("scan image");
            img
        })
        .collect()
}

#[test]
fn scan_images_and_integration_are_the_same_bits_on_every_level() {
    let configs: [(&str, Box<Tweak>); 4] = [
        ("north-up, decimated 4 m high-pass", Box::new(|c| c.highpass_sigma_m = 4.0)),
        ("north-up, exact 2 m high-pass", Box::new(|c| c.highpass_sigma_m = 2.0)),
        ("radar frame, ring normalisation, no high-pass", Box::new(|c| {
            c.north_up = false;
            c.normalise = true;
            c.highpass_sigma_m = 0.0;
        })),
        ("north-up, no motion compensation", Box::new(|c| c.motion_compensation = false)),
    ];
    for (name, cfg) in configs {
        let (mut a, mut b) = (stage(&cfg), stage(&cfg));
        let ia = with_max_level(SimdLevel::Baseline, || scan_images(&mut a));
        let ib = with_max_level(SimdLevel::detected(), || scan_images(&mut b));
        for (k, (x, y)) in ia.iter().zip(&ib).enumerate() {
            same_bits(&format!("{name}: scan image {k}"), x.linear_power(), y.linear_power());
            assert_eq!(x, y, "{name}: scan image {k} (index, frame)");
        }
        // Three scans, one re-registered by 0.3° (run path with per-cell weights) and one by
        // 25° (per-cell gathers); the frame at the last scan's pose.
        let turned = |s: &ScanImage, deg: f64| s.moved(s.world_from_radar().compose(&Pose2::new(0.1, -0.2, deg.to_radians())));
        let end = ia[3].world_from_radar();
        let frame = Pose2::new(0.0, 0.0, end.yaw_rad).compose(&end.inverse());
        let north = Pose2::new(-end.x_m, -end.y_m, 0.0);
        for (set, f) in [(vec![0usize, 1, 2, 3], north), (vec![1, 2, 3], frame), (vec![3], north)] {
            let run = |stage: &mut ImageStage, imgs: &[ScanImage]| {
                let (t1, t2) = (turned(&imgs[1], 0.3), turned(&imgs[2], 25.0));
                let refs: Vec<&ScanImage> = set.iter().map(|&k| match k {
                    1 => &t1,
                    2 => &t2,
                    _ => &imgs[k],
                }).collect();
                let mut out = vec![0.0f32; 512 * 512];
                let frac = stage.integrate_into(&refs, f, &mut out).expect("integrate");
                (out, frac)
            };
            let (oa, fa) = with_max_level(SimdLevel::Baseline, || run(&mut a, &ia));
            let (ob, fb) = with_max_level(SimdLevel::detected(), || run(&mut b, &ia));
            same_bits(&format!("{name}: integrated {set:?}"), &oa, &ob);
            assert_eq!(fa.to_bits(), fb.to_bits(), "{name}: valid fraction");
            assert!(fa > 0.2, "{name}: only {fa} of the image holds data");
        }
    }
}

#[test]
fn sliding_window_of_scan_images_is_the_same_bits_on_every_level() {
    let mut st = stage(|c| c.highpass_sigma_m = 0.0);
    let imgs = scan_images(&mut st);
    // Yaw corrections on two of them (rotated warps), one large (gathers).
    let mut seq: Vec<ScanImage> = imgs.clone();
    seq.push(imgs[1].moved(imgs[1].world_from_radar().compose(&Pose2::new(0.0, 0.0, 0.2f64.to_radians()))));
    seq.push(imgs[2].moved(imgs[2].world_from_radar().compose(&Pose2::new(0.3, 0.0, -0.4f64.to_radians()))));
    seq.push(imgs[0].moved(imgs[0].world_from_radar().compose(&Pose2::new(0.0, 0.0, 0.6))));
    seq.extend(imgs.iter().cloned());
    let centre = imgs[0].world_from_radar();
    let run = || {
        let mut integ = SlidingScanIntegrator::new(512, 0.4, 3, centre.x_m, centre.y_m).expect("sliding");
        let mut states = Vec::new();
        for (k, s) in seq.iter().enumerate() {
            if k % 4 == 3 {
                let at = s.world_from_radar();
                integ.push_at(s, at.x_m, at.y_m).expect("push_at");
            } else {
                integ.push(s).expect("push");
            }
            let (mut ps, mut ms) = (vec![0.0f32; 512 * 512], vec![0.0f32; 512 * 512]);
            integ.power_sums_into(&mut ps).expect("power sums");
            integ.mask_sums_into(&mut ms).expect("mask sums");
            states.push((integ.mean_db().to_vec(), ps, ms, integ.valid_fraction()));
        }
        states
    };
    let (a, b) = both(run);
    for (k, (x, y)) in a.iter().zip(&b).enumerate() {
        same_bits(&format!("push {k}: mean"), &x.0, &y.0);
        same_bits(&format!("push {k}: power sums"), &x.1, &y.1);
        same_bits(&format!("push {k}: mask sums"), &x.2, &y.2);
        assert_eq!(x.3.to_bits(), y.3.to_bits(), "push {k}: valid fraction");
    }
    assert!(a.last().is_some_and(|s| s.3 > 0.3));
}

#[test]
fn cartesian_plans_and_polar_integrators_are_the_same_bits_on_every_level() {
    let d = data();
    let az: Vec<f64> = (0..d.azimuths).map(|a| a as f64 * std::f64::consts::TAU / d.azimuths as f64).collect();
    let mut geo = PolarGeometry::new(&d.range_m, &az).expect("geometry");
    geo.gate_min_m = Some(3.0);
    let grid = CartesianGrid::square(512, 0.4, ImageFrame::World);
    // Full rows (revolution 0 has every azimuth); its NaN bins stay.
    let power = &d.revs[0].power_db;
    assert_eq!(power.len(), az.len() * d.range_m.len());
    let polar_linear: Vec<f32> = power.iter().map(|&v| if v.is_nan() { 0.0 } else { 10f32.powf(v / 10.0) }).collect();
    let symmetric = CartesianPlan::new(&geo, &grid, &[Pose2::identity()]).expect("plan");
    let general = CartesianPlan::new_general(&geo, &grid, &[Pose2::identity()]).expect("plan").with_fill(f32::NAN);
    let moving = CartesianPlan::new(&geo, &grid, &d.revs[0].rows).expect("plan");
    assert!(symmetric.is_symmetric() && !general.is_symmetric() && !moving.is_symmetric());
    for (name, plan) in [("symmetric", &symmetric), ("general", &general), ("motion compensated", &moving)] {
        let (a, b) = both(|| {
            let mut out = vec![0.0f32; grid.cells()];
            plan.apply(power, &mut out).expect("apply");
            let mut lin = vec![0.0f32; grid.cells()];
            let n = plan.apply_db_to_linear(power, &mut lin).expect("linear");
            let mut sum = vec![0.0f32; grid.cells()];
            let mut counts = vec![0u32; grid.cells()];
            plan.accumulate(&polar_linear, &mut sum, &mut counts).expect("accumulate");
            (out, lin, n, sum, counts)
        });
        same_bits(&format!("{name}: apply"), &a.0, &b.0);
        same_bits(&format!("{name}: dB to linear"), &a.1, &b.1);
        assert_eq!(a.2, b.2, "{name}: valid cells");
        same_bits(&format!("{name}: accumulate"), &a.3, &b.3);
        assert_eq!(a.4, b.4, "{name}: counts");
    }
    // The integrators of polar scans: three revolutions, each with its own motion-compensated plan.
    let full: Vec<&Rev> = d.revs.iter().filter(|r| r.azimuth_rad.len() == az.len()).collect();
    let plans: Vec<CartesianPlan> = full.iter().map(|r| CartesianPlan::new(&geo, &grid, &r.rows).expect("plan")).collect();
    let (a, b) = both(|| {
        let mut spatial = SpatialIntegrator::new(grid).expect("integrator");
        let mut sliding = SlidingIntegrator::new(grid, 2).expect("sliding");
        let mut outs = Vec::new();
        for (plan, r) in plans.iter().zip(&full) {
            spatial.add(plan, &r.power_db, PowerScale::Log { db_per_unit: 1.0 }).expect("add");
            sliding.push(plan, &r.power_db, PowerScale::Log { db_per_unit: 1.0 }).expect("push");
            let (mut m, mut s) = (vec![0.0f32; grid.cells()], vec![0.0f32; grid.cells()]);
            spatial.mean_db_into(&mut m).expect("mean");
            sliding.mean_db_into(&mut s).expect("mean");
            let mut l = vec![0.0f32; grid.cells()];
            sliding.mean_linear_into(&mut l).expect("mean");
            outs.push((m, s, l));
        }
        outs
    });
    for (k, (x, y)) in a.iter().zip(&b).enumerate() {
        same_bits(&format!("spatial integrator after {k}"), &x.0, &y.0);
        same_bits(&format!("sliding integrator (dB) after {k}"), &x.1, &y.1);
        same_bits(&format!("sliding integrator (linear) after {k}"), &x.2, &y.2);
    }
}
