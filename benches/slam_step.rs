//! Criterion benchmark: the whole SLAM step of one revolution (issue 4 §5; WORKLOADS.md
//! `pipeline N=1024, 1024², k=300`), on simulated data so that every input is real:
//!
//! 1. range processing of both ramps (N = 1024 samples, 360 azimuths, 389 gated bins,
//!    Doppler-free combination with the stationary radial velocity of each azimuth);
//! 2. the motion-compensated scan image (each row at its dead-reckoned pose, slant → ground
//!    range, 1024² cells of 0.2 m = ±102.4 m);
//! 3. integration with the two previous scans (3 rigid warps into the north-up image frame,
//!    linear power mean, 4 m Gaussian high-pass, floor) — the pipeline's `match_scans = 3`;
//! 4. matching with rotation against a stored landmark-frame image (cached spectrum):
//!    `RotationSearch` over ±1° in 0.5° steps around the predicted rotation, 2 refinements
//!    (the pipeline's defaults), coarse to fine (`matching.downsample = 4`): the angle search
//!    on 4×4 block averages (256²), then one full-resolution derotation, a windowed phase
//!    correlation around the coarse shift and the joint (θ, t) Newton step (docs/slam.md);
//! 5. EKF with k = 300 landmark frames (state 903, the WORKLOADS `ekf_step` filter):
//!    predict + the update from this match (frame k−1) + a loop update (frame 0).
//!
//! Data: `park` seed 1 with the WORKLOADS radar geometry at N = 1024 (fs = N kHz, N/2 bins over
//! 128 m); revolutions 0..=11 are simulated and dead-reckoned once outside the timed loop;
//! the stored frame is the integrated image at revolution 7, the timed revolution is 11
//! (≈ 4 s later). The timed loop re-processes revolution 11 (same cost every time); the EKF
//! is a live filter (gate open) as in `benches/slam.rs`.
//!
//! `cargo bench -p k2pi-core --bench slam_step -- --warm-up-time 1 --measurement-time 3`
//! (times are the benchmark thread's CPU time, `benches/thread_cpu.rs`: the machine is shared)
//! The Python peers of the same step, same inputs: `benches/peers/pipeline.py`.
#![allow(clippy::unwrap_used, clippy::expect_used)] // a benchmark with a broken setup should stop, loudly

use std::hint::black_box;

use criterion::{Criterion, criterion_group, criterion_main};

mod thread_cpu;
use thread_cpu::ThreadCpu;
use k2pi_core::correlate::{CorrelatorConfig, RotationSearch};
use k2pi_core::dead_reckoning::{DeadReckoner, DeadReckoningConfig, Matrix3, yaw_from_heading};
use k2pi_core::ekf::TrajectoryEkf;
use k2pi_core::image_stage::{ImageStage, ImageStageConfig, ScanImage, row_times};
use k2pi_core::range::{Beats, RangeOptions, RangeProcessor, RangeScratch};
use k2pi_core::rng::Rng;
use k2pi_core::sim::{Revolution, Simulator, scenario::Scenario};
use k2pi_core::{Pose2, RadarConfig, wrap_angle};

const W: usize = 1024;
const CELL_M: f64 = 0.2;
const K_FRAMES: usize = 300;
const STORED_REV: usize = 7;
const TIMED_REV: usize = 11;
/// The angle search's block-averaging factor (the coarse level is 256²).
const DOWNSAMPLE: usize = 4;

/// The WORKLOADS `range_fft/N` geometry (as `benches/range.rs`): fs = N kHz, N/2 bins over 128 m.
fn workload_config(n: usize) -> RadarConfig {
    let mut cfg = RadarConfig::k2pi();
    cfg.samples_per_ramp = n;
    cfg.sample_rate_hz = n as f64 * 1000.0;
    let hz_per_m = 1000.0 * n as f64 / 256.0;
    cfg.sweep_bandwidth_hz = hz_per_m * k2pi_core::physics::SPEED_OF_LIGHT_MPS / 2.0 * cfg.ramp_duration_s;
    cfg
}

/// The `ekf_*/k` initial state of WORKLOADS.md (as `benches/slam.rs`).
fn ekf_filter(k: usize) -> TrajectoryEkf {
    let n = 3 + 3 * k;
    let mut rng = Rng::new(20240611);
    let g: Vec<f64> = (0..n * n).map(|_| rng.normal()).collect();
    let mut p = vec![0.0; n * n];
    for i in 0..n {
        for j in 0..=i {
            let s: f64 = (0..n).map(|l| g[i * n + l] * g[j * n + l]).sum();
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
    let mut f = TrajectoryEkf::from_state(&x, &p).expect("workload EKF");
    f.gate_mahalanobis2 = f64::INFINITY;
    f
}

/// Everything the step owns, planned once.
struct Step {
    cfg: RadarConfig,
    rp: RangeProcessor,
    scratch: RangeScratch,
    power: Vec<f32>,
    v_r: Vec<f64>,
    stage: ImageStage,
    t_rows: Vec<f64>,
    rows: Vec<Pose2>,
    mount: Pose2,
    dr: DeadReckoner,
    /// scans[0], scans[1]: the two previous revolutions; scans[2]: the current one.
    scans: [ScanImage; 3],
    image: Vec<f32>,
    search: RotationSearch,
    psi_stored: f64,
    stored_pose: Pose2,
    /// The stored frame's image (for the untimed comparison with the full search).
    full_reference: Vec<f32>,
    ekf: TrajectoryEkf,
}

impl Step {
    /// Range processing of both ramps of `rev`, at the dead-reckoned speed `speed_mps`.
    fn range(&mut self, rev: &Revolution, speed_mps: f64) {
        for (v, &a) in self.v_r.iter_mut().zip(&rev.encoder_angle_rad) {
            *v = -speed_mps * a.cos();
        }
        self.rp
            .process(Beats::I16(&rev.beats), rev.azimuths(), Some(&self.v_r), &mut self.power, &mut self.scratch)
            .expect("range processing");
    }

    /// The motion-compensated scan image of the processed revolution into `scans[slot]`.
    fn scan_image(&mut self, rev: &Revolution, slot: usize) {
        let t_mid = row_times(&rev.t_s, &rev.encoder_angle_rad, &mut self.t_rows).expect("row times");
        for (p, &t) in self.rows.iter_mut().zip(&self.t_rows) {
            *p = pose(&self.dr, t).compose(&self.mount);
        }
        let mid = pose(&self.dr, t_mid).compose(&self.mount);
        self.stage
            .scan_image_into(&rev.encoder_angle_rad, &self.power, mid, &self.rows, &mut self.scans[slot])
            .expect("scan image");
    }

    /// The integrated image of the three scans in the north-up image frame at `t_end_s`;
    /// returns (ψ_k, world_from_vehicle at t_end).
    fn integrate(&mut self, t_end_s: f64) -> (f64, Pose2) {
        let end = pose(&self.dr, t_end_s);
        let psi = end.yaw_rad;
        let image_from_world = Pose2::new(0.0, 0.0, psi).compose(&end.inverse());
        let [a, b, c] = &self.scans;
        self.stage.integrate_into(&[a, b, c], image_from_world, &mut self.image).expect("integrate");
        (psi, end)
    }

    /// Rotation search around the dead-reckoned relative rotation; returns the measurement
    /// `frame_from_vehicle` of the stored frame.
    fn matching(&mut self, psi_k: f64, end: Pose2) -> (Pose2, [[f64; 3]; 3], bool) {
        let dtheta = wrap_angle(end.yaw_rad - self.stored_pose.yaw_rad);
        let rho = wrap_angle(self.psi_stored + dtheta - psi_k);
        let step = 0.5f64.to_radians();
        let cands: [f64; 5] = std::array::from_fn(|i| rho + (i as f64 - 2.0) * step);
        let m = self.search.match_image(&self.image, &cands).expect("match");
        let (p, cov) = m.reference_from_current(CELL_M);
        let z = Pose2::new(0.0, 0.0, -self.psi_stored).compose(&Pose2::new(p[0], p[1], p[2])).compose(&Pose2::new(0.0, 0.0, psi_k));
        (z, cov, m.accepted)
    }

    /// Predict + the update from the match (frame k−1, expressed as the correction of the
    /// match over the dead-reckoned relative pose) + a loop update (frame 0).
    fn ekf(&mut self, z_match: Pose2, match_cov: [[f64; 3]; 3], dr_rel: Pose2) {
        let q = [[0.05f64.powi(2), 0.0, 0.0], [0.0, 0.05f64.powi(2), 0.0], [0.0, 0.0, 0.5f64.to_radians().powi(2)]];
        let mut r = [[0.1f64.powi(2), 0.0, 0.0], [0.0, 0.1f64.powi(2), 0.0], [0.0, 0.0, 0.5f64.to_radians().powi(2)]];
        for (i, row) in r.iter_mut().enumerate() {
            row[i] += match_cov[i][i];
        }
        self.ekf.predict(Pose2 { x_m: 1.0, y_m: 0.0, yaw_rad: 0.02 }, q).expect("predict");
        let k = K_FRAMES;
        let correction = dr_rel.inverse().compose(&z_match);
        let z_seq = self.ekf.predicted_measurement(k - 1).expect("h").compose(&correction);
        black_box(self.ekf.update_relative(k - 1, z_seq, r).expect("update"));
        let zl = self.ekf.predicted_measurement(0).expect("h");
        let z_loop = Pose2 { x_m: zl.x_m - 0.08, y_m: zl.y_m + 0.04, yaw_rad: zl.yaw_rad - 0.004 };
        black_box(self.ekf.update_relative(0, z_loop, r).expect("update"));
    }
}

/// The dead-reckoned pose at `t_s` clamped to the reckoner's span (as the pipeline does: the
/// last azimuths of a revolution may come after its last odometer message).
fn pose(dr: &DeadReckoner, t_s: f64) -> Pose2 {
    let (a, b) = dr.span_s();
    dr.pose_at(t_s.clamp(a, b)).expect("pose").pose
}

fn speed_mps(dr: &DeadReckoner, t0: f64, t1: f64) -> f64 {
    let (a, b) = (pose(dr, t0), pose(dr, t1));
    (b.x_m - a.x_m).hypot(b.y_m - a.y_m) / (t1 - t0)
}

fn setup() -> (Step, Vec<Revolution>) {
    let cfg = workload_config(1024);
    let mut sim = Simulator::new(Scenario::builtin("park").expect("park"), 1, cfg.clone()).expect("simulator");
    let revs: Vec<Revolution> = (0..=TIMED_REV).map(|_| sim.next_revolution().expect("revolution")).collect();
    let first = &revs[0];
    let yaw0 = first.compass.first().map_or(first.true_pose[0].yaw_rad, |c| yaw_from_heading(c.heading_rad));
    let start = Pose2::new(first.true_pose[0].x_m, first.true_pose[0].y_m, yaw0);
    let mut dr = DeadReckoner::new(DeadReckoningConfig::default(), first.t_s[0], start, Matrix3::identity() * 1e-4).expect("dr");
    for rev in &revs {
        let odo: Vec<(f64, f64)> = rev.odometer.iter().map(|m| (m.t_s, m.distance_m)).collect();
        let cmp: Vec<(f64, f64)> = rev.compass.iter().map(|m| (m.t_s, m.heading_rad)).collect();
        dr.push_streams(&odo, &cmp).expect("sensors");
    }
    let rp = RangeProcessor::new(&cfg, RangeOptions::default()).expect("range plan");
    let bins = rp.bins();
    let mut sc = ImageStageConfig::new(cfg.azimuths_per_revolution);
    sc.width = W;
    sc.cell_m = CELL_M;
    sc.height_difference_m = cfg.mount_height_m - 1.5;
    let stage = ImageStage::new(&rp.range_axis_m(), sc).expect("image stage");
    let scratch = rp.make_scratch();
    let n_az = cfg.azimuths_per_revolution;
    let mut step = Step {
        mount: Pose2::new(cfg.mount_x_m, cfg.mount_y_m, 0.0),
        cfg: cfg.clone(),
        rp,
        scratch,
        power: vec![0.0; n_az * bins],
        v_r: vec![0.0; n_az],
        stage,
        t_rows: vec![0.0; n_az],
        rows: vec![Pose2::identity(); n_az],
        dr,
        scans: [ScanImage::new(W), ScanImage::new(W), ScanImage::new(W)],
        image: vec![0.0; W * W],
        search: RotationSearch::with_downsample(W, W, CorrelatorConfig::default(), DOWNSAMPLE).expect("search"),
        psi_stored: 0.0,
        stored_pose: Pose2::identity(),
        full_reference: Vec::new(),
        ekf: ekf_filter(K_FRAMES),
    };
    // The stored landmark frame: revolutions STORED_REV−2..=STORED_REV integrated.
    let t_end = |r: &Revolution| r.t_s[r.t_s.len() - 1];
    let mut prev_t = revs[0].t_s[0];
    for (k, rev) in revs.iter().enumerate() {
        let v = speed_mps(&step.dr, prev_t, t_end(rev).max(prev_t + 1e-3));
        prev_t = t_end(rev);
        step.range(rev, v);
        if k + 2 >= STORED_REV && k <= STORED_REV {
            let slot = k + 2 - STORED_REV;
            step.scan_image(rev, slot);
        }
        if k == STORED_REV {
            let (psi, end) = step.integrate(t_end(rev));
            step.search.set_reference(&step.image).expect("reference");
            step.psi_stored = psi;
            step.stored_pose = end;
            step.full_reference = step.image.clone();
        }
        if k + 2 >= TIMED_REV && k < TIMED_REV {
            step.scan_image(rev, k + 2 - TIMED_REV);
        }
    }
    (step, revs)
}

fn bench_step(c: &mut Criterion<ThreadCpu>) {
    let (mut step, revs) = setup();
    let rev = &revs[TIMED_REV];
    let t_end = rev.t_s[rev.t_s.len() - 1];
    let v = speed_mps(&step.dr, revs[TIMED_REV - 1].t_s[revs[TIMED_REV - 1].t_s.len() - 1], t_end);
    // One untimed pass, checked: the match must agree with dead reckoning to ~a metre.
    step.range(rev, v);
    step.scan_image(rev, 2);
    let (psi, end) = step.integrate(t_end);
    let (z, cov, accepted) = step.matching(psi, end);
    let dr_rel = step.stored_pose.between(&end);
    let err = (z.x_m - dr_rel.x_m).hypot(z.y_m - dr_rel.y_m);
    assert!(accepted && err < 1.5, "match {z:?} vs dead reckoning {dr_rel:?} (err {err:.2} m)");
    println!(
        "slam_step: park seed 1, rev {TIMED_REV} vs frame at rev {STORED_REV}: match ({:.2}, {:.2}) m, {:.2}°; dead reckoning ({:.2}, {:.2}) m, {:.2}°; {} azimuths x {} bins; {W}² cells of {CELL_M} m",
        z.x_m, z.y_m, z.yaw_rad.to_degrees(), dr_rel.x_m, dr_rel.y_m, dr_rel.yaw_rad.to_degrees(), rev.azimuths(), step.rp.bins()
    );
    // The true relative pose (the simulator's world_from_vehicle at both revolutions' ends), and
    // the full-resolution search on the same images for comparison (untimed).
    let true_end = |r: &Revolution| r.true_pose[r.true_pose.len() - 1];
    let truth = true_end(&revs[STORED_REV]).between(&true_end(rev));
    let mut full = RotationSearch::new(W, W, CorrelatorConfig::default()).expect("search");
    full.set_reference(&step.full_reference).expect("reference");
    std::mem::swap(&mut step.search, &mut full);
    let (zf, _, _) = step.matching(psi, end);
    std::mem::swap(&mut step.search, &mut full);
    println!(
        "slam_step: truth ({:.2}, {:.2}) m, {:.2}°; the full-resolution search: ({:.2}, {:.2}) m, {:.2}°",
        truth.x_m, truth.y_m, truth.yaw_rad.to_degrees(), zf.x_m, zf.y_m, zf.yaw_rad.to_degrees()
    );
    let _ = &step.cfg;
    // The rotation the two integrated images actually differ by: each scan row is drawn at its
    // dead-reckoned pose, so an image is rotated by the mean dead-reckoning yaw error of its
    // three scans' azimuths (the compass disturbance drifts within a revolution); the match
    // measures that, not the end-pose difference.
    let mean_yaw_err = |ks: std::ops::RangeInclusive<usize>| {
        let mut sum = 0.0;
        let mut n = 0.0;
        for r in &revs[ks] {
            for (t, tp) in r.t_s.iter().zip(&r.true_pose) {
                sum += wrap_angle(pose(&step.dr, *t).yaw_rad - tp.yaw_rad);
                n += 1.0;
            }
        }
        sum / n
    };
    let image_rot = mean_yaw_err(TIMED_REV - 2..=TIMED_REV) - mean_yaw_err(STORED_REV - 2..=STORED_REV);
    let correction = wrap_angle(z.yaw_rad - dr_rel.yaw_rad);
    println!(
        "slam_step: the images' own relative rotation (mean dead-reckoning yaw error of their scans, current − stored) {:.2}°: the match corrects dead reckoning by {:.2}° (from {:.2}° to {:.2}°; the truth of the end poses is {:.2}°)",
        -image_rot.to_degrees(), correction.to_degrees(), dr_rel.yaw_rad.to_degrees(), z.yaw_rad.to_degrees(), truth.yaw_rad.to_degrees()
    );

    let mut g = c.benchmark_group("slam_step");
    g.sample_size(10);
    g.bench_function("1_range_both_ramps/N=1024", |b| b.iter(|| step.range(black_box(rev), v)));
    g.bench_function("2_scan_image/1024", |b| b.iter(|| step.scan_image(black_box(rev), 2)));
    g.bench_function("3_integrate_3_scans_highpass/1024", |b| b.iter(|| black_box(step.integrate(t_end))));
    g.bench_function("4_match_rotation_5x_coarse_to_fine/1024", |b| b.iter(|| black_box(step.matching(psi, end))));
    g.bench_function("5_ekf_predict_2_updates/k=300", |b| b.iter(|| step.ekf(z, cov, dr_rel)));
    g.bench_function("whole/N=1024,1024²,k=300", |b| {
        b.iter(|| {
            step.range(black_box(rev), v);
            step.scan_image(rev, 2);
            let (psi, end) = step.integrate(t_end);
            let (z, cov, _) = step.matching(psi, end);
            step.ekf(z, cov, step.stored_pose.between(&end));
        })
    });
    g.finish();
}

criterion_group! {
    name = benches;
    config = Criterion::default().with_measurement(ThreadCpu);
    targets = bench_step
}
criterion_main!(benches);
