//! Criterion benchmarks: imaging. Run by `cargo bench` from the workspace root; workloads
//! follow `../shared/bench/WORKLOADS.md` (`polar2cart/W=512,c=0.4`, `polar2cart/W=1024,c=0.2`),
//! plus the integration of 10 scans into 1024² and an Oxford-sized scan (400 × 3768) → 1024².
//!
//! The WORKLOADS polar input is the `range_fft/N=1024` reference output; the timing of a
//! gather does not depend on the values, so this bench uses deterministic pseudo-random dB
//! values of the same shape (the peer script `benches/peers/polar2cart.py` uses the exact
//! input and checks the output).
//!
//! Quick run: `cargo bench --bench imaging -- --warm-up-time 1 --measurement-time 3`
#![allow(clippy::unwrap_used, clippy::expect_used)] // a benchmark with a broken setup should stop, loudly

use criterion::{Criterion, criterion_group, criterion_main};
use k2pi_core::Pose2;
use k2pi_core::image_stage::{ImageStage, ImageStageConfig, ScanImage, SlidingScanIntegrator};
use k2pi_core::integrate::{PowerScale, SlidingIntegrator, SpatialIntegrator};
use k2pi_core::polar2cart::{CartesianGrid, CartesianPlan, ImageFrame, PolarGeometry};
use k2pi_core::rng::Rng;
use std::f64::consts::{FRAC_PI_2, TAU};
use std::hint::black_box;
use std::time::Duration;

/// CPU time of the calling thread (ns), from `/proc/thread-self/schedstat` (Linux): on this
/// shared machine wall time mostly measures the other jobs, CPU time the work done. `None`
/// where the file does not exist (then the benches fall back to wall time).
fn thread_cpu_ns() -> Option<u64> {
    let s = std::fs::read_to_string("/proc/thread-self/schedstat").ok()?;
    s.split_whitespace().next()?.parse().ok()
}

/// Times `iters` calls of `f` in thread CPU time (wall time if unavailable).
fn cpu_iter<F: FnMut()>(iters: u64, mut f: F) -> Duration {
    let wall = std::time::Instant::now();
    let t0 = thread_cpu_ns();
    for _ in 0..iters {
        f();
    }
    match (t0, thread_cpu_ns()) {
        (Some(a), Some(b)) => Duration::from_nanos(b.saturating_sub(a)),
        _ => wall.elapsed(),
    }
}

/// WORKLOADS geometry: row a is azimuth a·1° clockwise from north, i.e. CCW-from-east angle
/// π/2 − a·1° in a north-up world grid; column g is range 3 + 0.25·g m.
fn workload_geometry() -> PolarGeometry {
    let az: Vec<f64> = (0..360).map(|a| FRAC_PI_2 - (a as f64).to_radians()).collect();
    let r: Vec<f64> = (0..389).map(|g| 3.0 + 0.25 * g as f64).collect();
    PolarGeometry::new(&r, &az).expect("workload geometry")
}

fn polar_values(n: usize, seed: u64) -> Vec<f32> {
    let mut rng = Rng::new(seed);
    (0..n).map(|_| (rng.uniform() * 60.0) as f32).collect()
}

fn polar2cart(c: &mut Criterion) {
    let geo = workload_geometry();
    let power = polar_values(360 * 389, 1);
    for (w, cell) in [(512usize, 0.4f64), (1024, 0.2)] {
        let grid = CartesianGrid::square(w, cell, ImageFrame::World);
        let plan = CartesianPlan::new(&geo, &grid, &[Pose2::identity()]).expect("plan");
        let mut out = vec![0.0f32; w * w];
        c.bench_function(&format!("polar2cart/W={w},c={cell}"), |b| {
            b.iter_custom(|it| cpu_iter(it, || { black_box(plan.apply(black_box(&power), black_box(&mut out))).ok(); }))
        });
        let general = CartesianPlan::new_general(&geo, &grid, &[Pose2::identity()]).expect("plan");
        assert!(plan.is_symmetric() && !general.is_symmetric());
        c.bench_function(&format!("polar2cart/general_table/W={w},c={cell}"), |b| {
            b.iter_custom(|it| cpu_iter(it, || { black_box(general.apply(black_box(&power), black_box(&mut out))).ok(); }))
        });
    }
    let grid = CartesianGrid::square(512, 0.4, ImageFrame::World);
    c.bench_function("polar2cart/plan_build/W=512,c=0.4", |b| {
        b.iter_custom(|it| cpu_iter(it, || { black_box(CartesianPlan::new(black_box(&geo), &grid, &[Pose2::identity()])).ok(); }))
    });
}

fn oxford(c: &mut Criterion) {
    // 400 azimuths, clockwise (Navtech), 3768 bins of 0.0438 m; 1024² cells of 0.3 m (±153.6 m).
    let az: Vec<f64> = (0..400).map(|a| -((13 + 14 * a) as f64) * TAU / 5600.0).collect();
    let r: Vec<f64> = (0..3768).map(|g| 0.0438 * g as f64).collect();
    let geo = PolarGeometry::new(&r, &az).expect("oxford geometry");
    let grid = CartesianGrid::square(1024, 0.3, ImageFrame::Vehicle);
    let plan = CartesianPlan::new(&geo, &grid, &[Pose2::identity()]).expect("plan");
    let power = polar_values(400 * 3768, 2);
    let mut out = vec![0.0f32; 1024 * 1024];
    c.bench_function("polar2cart/oxford_400x3768_to_1024,c=0.3", |b| {
        b.iter_custom(|it| cpu_iter(it, || { black_box(plan.apply(black_box(&power), black_box(&mut out))).ok(); }))
    });
}

fn integration(c: &mut Criterion) {
    // 10 scans 1 m apart along a slightly curving track, each with its own per-azimuth poses
    // (moving at 1 m per revolution); plans built outside the timed loop.
    let geo = workload_geometry();
    let grid = CartesianGrid {
        width: 1024,
        height: 1024,
        cell_m: 0.2,
        centre_x_m: 5.0,
        centre_y_m: 0.0,
        frame: ImageFrame::World,
    };
    let plans: Vec<CartesianPlan> = (0..10)
        .map(|k| {
            let poses: Vec<Pose2> = (0..360)
                .map(|a| {
                    let s = k as f64 + a as f64 / 360.0;
                    Pose2::new(s, 0.05 * s * s, 0.01 * s)
                })
                .collect();
            CartesianPlan::new(&geo, &grid, &poses).expect("plan")
        })
        .collect();
    let scans: Vec<Vec<f32>> = (0..10).map(|k| polar_values(360 * 389, 10 + k)).collect();
    let mut integ = SpatialIntegrator::new(grid).expect("integrator");
    let mut out = vec![0.0f32; grid.cells()];
    c.bench_function("integrate/10_scans_1024,c=0.2", |b| {
        b.iter_custom(|it| {
            cpu_iter(it, || {
                integ.reset();
                for (plan, scan) in plans.iter().zip(&scans) {
                    integ.add(plan, scan, PowerScale::Log { db_per_unit: 1.0 }).expect("add");
                }
                integ.mean_db_into(&mut out).expect("mean");
            })
        })
    });
    // Per revolution with the sliding window (window 10, already full): the newest scan in,
    // the oldest out, the mean in dB. Plans prebuilt as above (the plan build of the newest
    // scan is the next bench, not included here).
    let mut sliding = SlidingIntegrator::new(grid, 10).expect("sliding");
    for (plan, scan) in plans.iter().zip(&scans) {
        sliding.push(plan, scan, PowerScale::Log { db_per_unit: 1.0 }).expect("push");
    }
    let mut k = 0usize;
    c.bench_function("integrate/sliding_per_revolution_1024,c=0.2", |b| {
        b.iter_custom(|it| {
            cpu_iter(it, || {
                sliding.push(&plans[k % 10], &scans[k % 10], PowerScale::Log { db_per_unit: 1.0 }).expect("push");
                sliding.mean_db_into(&mut out).expect("mean");
                k += 1;
            })
        })
    });
    // The same 10 revolutions as the real-time pipeline integrates them: each made once, when
    // it arrives, into a motion-compensated north-up scan image (`ImageStage::scan_image_into`,
    // not timed here: `image_stage/scan_image`), then the 10 prepared images (linear power)
    // warped rigidly into the one north-up 1024² frame, mean in linear power with counts, to
    // dB. Each image carries a small yaw correction (±0.2°, as the filter's re-registration
    // gives; the warps take the contiguous-run path with per-cell weights); the
    // `,translations` variant has none (constant weights per row).
    let r: Vec<f64> = (0..389).map(|g| 3.0 + 0.25 * g as f64).collect();
    let mut cfg = ImageStageConfig::new(360);
    cfg.width = 1024;
    cfg.cell_m = 0.2;
    cfg.gate_min_m = 3.0;
    cfg.highpass_sigma_m = 0.0;
    let mut stage = ImageStage::new(&r, cfg).expect("image stage");
    let az: Vec<f64> = (0..360).map(|a| a as f64 * TAU / 360.0).collect();
    // Revolution k's scan image along `track` (revolutions → pose), each row at its own pose.
    let images_along = |stage: &mut ImageStage, track: &dyn Fn(f64) -> Pose2| -> Vec<ScanImage> {
        scans
            .iter()
            .enumerate()
            .map(|(k, scan)| {
                let rows: Vec<Pose2> = (0..360).map(|a| track(k as f64 + a as f64 / 360.0)).collect();
                let mut img = ScanImage::new(1024);
                stage.scan_image_into(&az, scan, track(k as f64 + 0.5), &rows, &mut img).expect("scan image");
                img
            })
            .collect()
    };
    // The same images re-registered with yaw corrections spread over ±0.2°.
    let turned_copies = |set: &[ScanImage]| -> Vec<ScanImage> {
        set.iter()
            .enumerate()
            .map(|(k, img)| img.moved(img.world_from_radar().compose(&Pose2::new(0.0, 0.0, (0.2 * (k as f64 - 4.5) / 4.5).to_radians()))))
            .collect()
    };
    let images = images_along(&mut stage, &|s: f64| Pose2::new(s, 0.05 * s * s, 0.01 * s));
    let turned = turned_copies(&images);
    let image_from_world = Pose2::new(-grid.centre_x_m, -grid.centre_y_m, 0.0);
    for (name, set) in [("integrate/10_scan_images_1024,c=0.2", &turned), ("integrate/10_scan_images_1024,c=0.2,translations", &images)] {
        let refs: Vec<&ScanImage> = set.iter().collect();
        c.bench_function(name, |b| {
            b.iter_custom(|it| cpu_iter(it, || { black_box(stage.integrate_into(&refs, image_from_world, &mut out).expect("integrate")); }))
        });
    }
    // The onboard form: per revolution ONE new scan image enters the 10-scan window and the
    // oldest leaves (`SlidingScanIntegrator::push`: the new image warped once into the fixed
    // north-up 1024² grid, the exact block window sums (one suffix step per push), counts,
    // the mean in dB). Realistic motion: 4 m and 0.3°
    // per revolution (heading 30°), each image motion-compensated as `image_stage` makes it;
    // the grid is centred on the middle of the 10 revolutions' track. `,yaw_corrections`:
    // every image re-registered with a ±0.2° yaw correction (rotated warps).
    let drive = |t: f64| {
        let yaw = 30f64.to_radians() + 0.3f64.to_radians() * t;
        Pose2::new(4.0 * t * 30f64.to_radians().cos(), 4.0 * t * 30f64.to_radians().sin(), yaw)
    };
    let drive_images = images_along(&mut stage, &drive);
    let drive_turned = turned_copies(&drive_images);
    let mid = drive(5.0);
    for (name, set) in [("integrate/sliding_scan_images_per_revolution_1024,c=0.2", &drive_images), ("integrate/sliding_scan_images_per_revolution_1024,c=0.2,yaw_corrections", &drive_turned)] {
        let mut integ = SlidingScanIntegrator::new(1024, 0.2, 10, mid.x_m, mid.y_m).expect("sliding");
        for img in set.iter() {
            integ.push(img).expect("push");
        }
        // Every phase of the 10-push cycle (the window sum has 2 or 3 terms, a suffix step
        // or none, by phase), printed once (wall time: the thread CPU clock of /proc is
        // updated at scheduler ticks, too coarse for one call; the minimum over 5 rounds of
        // each phase).
        let mut best = [f64::INFINITY; 10];
        for k in 0..50 {
            let t0 = std::time::Instant::now();
            integ.push(&set[k % 10]).expect("push");
            best[k % 10] = best[k % 10].min(t0.elapsed().as_secs_f64() * 1e3);
        }
        let mut sorted = best;
        sorted.sort_by(f64::total_cmp);
        println!("{name}: per push (wall, best of 5 per phase of the 10-push cycle): median {:.2} ms, slowest {:.2} ms, fastest {:.2} ms", sorted[5], sorted[9], sorted[0]);
        let mut k = 0usize;
        c.bench_function(name, |b| {
            b.iter_custom(|it| {
                cpu_iter(it, || {
                    integ.push(black_box(&set[k % 10])).expect("push");
                    k += 1;
                })
            })
        });
    }
    // The grid following the vehicle: `push_at` re-centres on each scan's radar position
    // (20 cells = 4 m per revolution) in the same pass as the push. The images are driven
    // forth and back (0, 1, …, 9, 8, …, 1, 0, …) so that every push moves the grid by one
    // revolution's travel, as on a long drive.
    let mut integ = SlidingScanIntegrator::new(1024, 0.2, 10, mid.x_m, mid.y_m).expect("sliding");
    for img in &drive_images {
        integ.push(img).expect("push");
    }
    let mut k = 9usize;
    c.bench_function("integrate/sliding_scan_images_push_at_per_revolution_1024,c=0.2", |b| {
        b.iter_custom(|it| {
            cpu_iter(it, || {
                k += 1;
                let img = &drive_images[if k % 18 < 10 { k % 18 } else { 18 - k % 18 }];
                let at = img.world_from_radar();
                integ.push_at(black_box(img), at.x_m, at.y_m).expect("push_at");
            })
        })
    });
    // Re-centring the full window by 20 cells (4 m) east and back (one shift per iteration).
    let mut integ = SlidingScanIntegrator::new(1024, 0.2, 10, mid.x_m, mid.y_m).expect("sliding");
    for img in &drive_images {
        integ.push(img).expect("push");
    }
    let mut east = true;
    c.bench_function("integrate/sliding_recentre_20_cells_1024,c=0.2", |b| {
        b.iter_custom(|it| {
            cpu_iter(it, || {
                let (x, y) = integ.centre_m();
                integ.recentre(x + if east { 4.0 } else { -4.0 }, y).expect("recentre");
                east = !east;
            })
        })
    });
    let poses: Vec<Pose2> = (0..360).map(|a| Pose2::new(a as f64 / 90.0, 0.0, 0.0)).collect();
    c.bench_function("integrate/plan_build_motion_compensated/1024,c=0.2", |b| {
        b.iter_custom(|it| cpu_iter(it, || { black_box(CartesianPlan::new(black_box(&geo), &grid, &poses)).ok(); }))
    });
}

/// The pipeline's image stage at the `slam_step` geometry (360 azimuths × 389 bins of 0.25 m,
/// 1024² cells of 0.2 m, slant → ground range for a 1.5 m height difference, 4 m high-pass),
/// in thread CPU time: the motion-compensated scan image of one revolution (driving at
/// 4 m/s, heading 30°, turning 3°/s), and the integrated image of three such scans (the
/// pipeline's `match_scans = 3`) in the north-up frame at the last pose, the middle scan
/// re-registered with a 0.3° yaw correction as the filter does; the same with the scans in
/// the radar frame (`north_up = false`: rotations by the yaw, per-cell gathers).
fn image_stage(c: &mut Criterion) {
    let n = 360;
    let r: Vec<f64> = (0..389).map(|g| 3.0 + 0.25 * g as f64).collect();
    let mut cfg = ImageStageConfig::new(n);
    cfg.width = 1024;
    cfg.cell_m = 0.2;
    cfg.height_difference_m = 1.5;
    let mut stage = ImageStage::new(&r, cfg).expect("image stage");
    let az: Vec<f64> = (0..n).map(|a| a as f64 * TAU / n as f64).collect();
    let pose_at = |t: f64| {
        let yaw = 30f64.to_radians() + 3f64.to_radians() * t;
        Pose2::new(4.0 * t * yaw.cos(), 4.0 * t * yaw.sin(), yaw)
    };
    let mut scans: Vec<ScanImage> = (0..3).map(|_| ScanImage::new(1024)).collect();
    let powers: Vec<Vec<f32>> = (0..3).map(|k| polar_values(n * r.len(), 40 + k)).collect();
    for (k, (scan, power)) in scans.iter_mut().zip(&powers).enumerate() {
        let rows: Vec<Pose2> = (0..n).map(|a| pose_at(k as f64 + a as f64 / n as f64)).collect();
        stage.scan_image_into(&az, power, pose_at(k as f64 + 0.5), &rows, scan).expect("scan image");
    }
    let rows: Vec<Pose2> = (0..n).map(|a| pose_at(2.0 + a as f64 / n as f64)).collect();
    let mut out = scans[2].clone();
    c.bench_function("image_stage/scan_image/1024,c=0.2", |b| {
        b.iter_custom(|it| cpu_iter(it, || stage.scan_image_into(&az, &powers[2], pose_at(2.5), &rows, &mut out).expect("scan image")))
    });
    let moved = scans[1].moved(scans[1].world_from_radar().compose(&Pose2::new(0.0, 0.0, 0.3f64.to_radians())));
    let end = pose_at(3.0);
    let image_from_world = Pose2::new(0.0, 0.0, end.yaw_rad).compose(&end.inverse());
    let mut img = vec![0.0f32; 1024 * 1024];
    c.bench_function("image_stage/integrate_3_scans_highpass/1024,c=0.2", |b| {
        b.iter_custom(|it| cpu_iter(it, || { black_box(stage.integrate_into(&[&scans[0], &moved, &scans[2]], image_from_world, &mut img).expect("integrate")); }))
    });
    // The same scans drawn in the radar frame (`north_up = false`, the layout before): the
    // warps rotate by the vehicle's yaw, per-cell gathers.
    let mut radar_stage = ImageStage::new(&r, ImageStageConfig { north_up: false, ..cfg }).expect("image stage");
    let mut radar_scans: Vec<ScanImage> = (0..3).map(|_| ScanImage::new(1024)).collect();
    for (k, (scan, power)) in radar_scans.iter_mut().zip(&powers).enumerate() {
        let rows: Vec<Pose2> = (0..n).map(|a| pose_at(k as f64 + a as f64 / n as f64)).collect();
        radar_stage.scan_image_into(&az, power, pose_at(k as f64 + 0.5), &rows, scan).expect("scan image");
    }
    let radar_moved = radar_scans[1].moved(radar_scans[1].world_from_radar().compose(&Pose2::new(0.0, 0.0, 0.3f64.to_radians())));
    c.bench_function("image_stage/integrate_3_scans_highpass_radar_frame/1024,c=0.2", |b| {
        b.iter_custom(|it| {
            cpu_iter(it, || {
                black_box(radar_stage.integrate_into(&[&radar_scans[0], &radar_moved, &radar_scans[2]], image_from_world, &mut img).expect("integrate"));
            })
        })
    });
    if std::env::var_os("K2PI_BENCH_SPLIT").is_some() {
        let mut plain = ImageStage::new(&r, ImageStageConfig { highpass_sigma_m: 0.0, ..cfg }).expect("image stage");
        c.bench_function("image_stage/split/integrate_3_scans_no_highpass", |b| {
            b.iter_custom(|it| cpu_iter(it, || { black_box(plain.integrate_into(&[&scans[0], &moved, &scans[2]], image_from_world, &mut img).expect("integrate")); }))
        });
        c.bench_function("image_stage/split/integrate_1_scan_no_highpass", |b| {
            b.iter_custom(|it| cpu_iter(it, || { black_box(plain.integrate_into(&[&scans[2]], image_from_world, &mut img).expect("integrate")); }))
        });
    }
}

criterion_group!(benches, polar2cart, oxford, integration, image_stage);
criterion_main!(benches);
