//! The K2Pi sensor and drive simulator, deterministic from a seed.
//!
//! A [`Simulator`] draws a [`scene::Scene`] from a [`scenario::Scenario`], drives the
//! vehicle along its [`trajectory::Trajectory`] and streams the run revolution by
//! revolution ([`Simulator::next_revolution`]): for every azimuth the beat samples of an
//! up and a down ramp ([`beat`]), the true pose, and the proprioceptive and GPS
//! messages of that revolution's time span ([`sensors`]). Nothing grows with the
//! length of the run.
//!
//! Timing: revolution r, azimuth k starts its up ramp at t = (r·A + k)·dwell, dwell =
//! 1/(rotation_rate_hz·A), A = azimuths per revolution; the down ramp follows at
//! t + ramp_duration_s. The encoder angle is θ_k = k·2π/A (CCW from the vehicle's x
//! axis); the antenna is taken to point at θ_k during both ramps (its 0.72° rotation
//! over the two ramps is neglected, well inside the 5° beam). Each azimuth uses the
//! vehicle pose at its own time (the vehicle moves up to 4 m per revolution), the
//! antenna sits at (mount_x_m, mount_y_m, mount_height_m) in the vehicle frame, and its
//! velocity (vehicle speed plus yaw rate × mount offset) gives the ego-Doppler.
//!
//! Randomness: `Rng::new(seed)` forked per component (scene 1, odometer 2, compass 3,
//! GPS 4, receiver noise 5 — forked again per revolution — leakage phase 6), so that
//! changing one model never shifts the others.

pub mod beam;
pub mod beat;
pub mod grid;
pub mod scenario;
pub mod scene;
pub mod sensors;
pub mod trajectory;

use crate::config::RadarConfig;
use crate::error::{K2piError, Result};
use crate::pose::Pose2;
use crate::rng::Rng;
use beam::{Antenna, Beam, MovingPoint};
use beat::{BeatSynth, Echo};
use scenario::Scenario;
use scene::{Scene, Segment, body_to_world, point_segment_distance};
use sensors::{Compass, CompassMsg, Gps, GpsMsg, Odometer, OdometerMsg, TruthMsg};
use trajectory::Trajectory;

/// Highest vehicle speed the scenario format allows (m/s): bounds the per-revolution
/// candidate search.
const MAX_SPEED_MPS: f64 = 15.0 / 3.6;

/// One antenna revolution of simulated data.
#[derive(Debug, Clone, Default, PartialEq)]
pub struct Revolution {
    /// Revolution number, from 0.
    pub index: usize,
    /// Time of each azimuth's up-ramp start (s), (A,).
    pub t_s: Vec<f64>,
    /// Encoder angle of each azimuth (rad, CCW from the vehicle x axis), (A,).
    pub encoder_angle_rad: Vec<f64>,
    /// Beat samples, (A, 2, N) row-major: ramp 0 = up, 1 = down.
    pub beats: Vec<i16>,
    /// Samples per ramp N.
    pub samples_per_ramp: usize,
    /// True `world_from_vehicle` pose at each azimuth time, (A,).
    pub true_pose: Vec<Pose2>,
    /// Odometer messages in [t_start, t_end).
    pub odometer: Vec<OdometerMsg>,
    /// Compass messages in [t_start, t_end).
    pub compass: Vec<CompassMsg>,
    /// GPS fixes in [t_start, t_end).
    pub gps: Vec<GpsMsg>,
    /// True poses at the odometer instants in [t_start, t_end).
    pub truth: Vec<TruthMsg>,
    /// ADC samples that clipped in this revolution.
    pub clipped_samples: usize,
    /// Echoes synthesised in this revolution (scatterer × azimuth pairs).
    pub echoes: usize,
}

impl Revolution {
    /// Number of azimuths.
    pub fn azimuths(&self) -> usize {
        self.t_s.len()
    }
}

/// The simulator (see the module documentation).
#[derive(Debug, Clone)]
pub struct Simulator {
    config: RadarConfig,
    scenario: Scenario,
    scene: Scene,
    trajectory: Trajectory,
    odometer: Odometer,
    compass: Compass,
    gps: Gps,
    synth: BeatSynth,
    beam: Beam,
    noise_rng: Rng,
    duration_s: f64,
    revolutions: usize,
    next_index: usize,
    // Per-revolution / per-azimuth scratch (reused: the hot path allocates nothing).
    walls_near: Vec<Segment>,
    movers_now: Vec<MovingPoint>,
    echoes: Vec<Echo>,
}

impl Simulator {
    /// A simulator of `scenario` with the radar `config`, deterministic from `seed`.
    pub fn new(scenario: Scenario, seed: u64, config: RadarConfig) -> Result<Self> {
        config.validate()?;
        let root = Rng::new(seed);
        let scene = Scene::new(&scenario, &root.fork(1));
        let trajectory = Trajectory::new(&scenario.trajectory)?;
        let odometer = Odometer::new(scenario.odometer.clone(), root.fork(2));
        let compass = Compass::new(scenario.compass.clone(), root.fork(3));
        let gps = Gps::new(scenario.gps.clone(), root.fork(4));
        let leak_phase = root.fork(6).uniform() * std::f64::consts::TAU;
        let synth = BeatSynth::new(&config, &scenario.frontend, leak_phase)?;
        let beam = Beam::new(&config, synth.lsb_per_sqrt_w());
        let mut duration_s = trajectory.duration_s();
        if let Some(cap) = scenario.duration_s {
            duration_s = duration_s.min(cap);
        }
        let rev_s = 1.0 / config.rotation_rate_hz;
        let revolutions = ((duration_s / rev_s) + 1e-9).floor() as usize;
        if revolutions == 0 {
            return Err(K2piError::invalid(
                "scenario",
                format!("the drive lasts {duration_s:.3} s, less than one antenna revolution ({rev_s} s)"),
            ));
        }
        Ok(Self {
            config,
            scenario,
            scene,
            trajectory,
            odometer,
            compass,
            gps,
            synth,
            beam,
            noise_rng: root.fork(5),
            duration_s,
            revolutions,
            next_index: 0,
            walls_near: Vec::new(),
            movers_now: Vec::new(),
            echoes: Vec::new(),
        })
    }

    /// A built-in scenario (`park`, `street`, `field`) with the default k2pi radar.
    pub fn builtin(name: &str, seed: u64) -> Result<Self> {
        Self::new(Scenario::builtin(name)?, seed, RadarConfig::k2pi())
    }

    /// The radar configuration.
    pub fn config(&self) -> &RadarConfig {
        &self.config
    }

    /// The scenario.
    pub fn scenario(&self) -> &Scenario {
        &self.scenario
    }

    /// The drawn scene.
    pub fn scene(&self) -> &Scene {
        &self.scene
    }

    /// The vehicle trajectory (ground truth at any time).
    pub fn trajectory(&self) -> &Trajectory {
        &self.trajectory
    }

    /// The beat synthesiser (gain staging, front-end response).
    pub fn synth(&self) -> &BeatSynth {
        &self.synth
    }

    /// The beam model (pattern, radar equation).
    pub fn beam(&self) -> &Beam {
        &self.beam
    }

    /// Duration of the simulated run (s): whole revolutions only are produced.
    pub fn duration_s(&self) -> f64 {
        self.duration_s
    }

    /// Number of revolutions in the run.
    pub fn revolutions(&self) -> usize {
        self.revolutions
    }

    /// The next revolution, or `None` when the drive is over.
    pub fn next_revolution(&mut self) -> Option<Revolution> {
        let mut rev = Revolution::default();
        if self.next_revolution_into(&mut rev) { Some(rev) } else { None }
    }

    /// Fills `rev` with the next revolution, reusing its buffers; false when the drive
    /// is over (then `rev` is left unchanged).
    pub fn next_revolution_into(&mut self, rev: &mut Revolution) -> bool {
        if self.next_index >= self.revolutions {
            return false;
        }
        let r = self.next_index;
        self.next_index += 1;
        let cfg = &self.config;
        let a_count = cfg.azimuths_per_revolution;
        let n = cfg.samples_per_ramp;
        let dwell = cfg.azimuth_dwell_s();
        let step = cfg.azimuth_step_rad();
        let t0 = (r * a_count) as f64 * dwell;
        let t_end = ((r + 1) * a_count) as f64 * dwell;

        rev.index = r;
        rev.samples_per_ramp = n;
        rev.t_s.clear();
        rev.encoder_angle_rad.clear();
        rev.true_pose.clear();
        rev.beats.resize(a_count * 2 * n, 0);
        rev.odometer.clear();
        rev.compass.clear();
        rev.gps.clear();
        rev.truth.clear();
        rev.clipped_samples = 0;
        rev.echoes = 0;

        // Occluders of this revolution: every wall within reach of the antenna path.
        let start = self.antenna_at(t0, 0.0);
        let reach = self.beam.far_m() + MAX_SPEED_MPS * (t_end - t0) + 2.0 + cfg.mount_x_m.hypot(cfg.mount_y_m);
        self.walls_near.clear();
        for w in &self.scene.walls {
            if point_segment_distance(start.x_m, start.y_m, w) <= reach {
                self.walls_near.push(*w);
            }
        }

        let mut noise = self.noise_rng.fork(r as u64);
        for k in 0..a_count {
            let t = t0 + k as f64 * dwell;
            let theta = k as f64 * step;
            let ant = self.antenna_at(t, theta);
            let pose = self.trajectory.state(t).pose;
            self.movers_now.clear();
            for m in &self.scene.movers {
                let st = m.state(t);
                for b in &m.body {
                    let (x, y) = body_to_world(&st, b);
                    self.movers_now.push(MovingPoint {
                        x_m: x,
                        y_m: y,
                        z_m: b.z_m,
                        rcs_m2: b.rcs_m2,
                        phase_rad: b.phase_rad,
                        vx_mps: st.vx_mps,
                        vy_mps: st.vy_mps,
                    });
                }
            }
            self.echoes.clear();
            self.beam.gather(&ant, &self.scene.index, &self.movers_now, &self.walls_near, &mut self.echoes);
            let out = &mut rev.beats[k * 2 * n..(k + 1) * 2 * n];
            rev.clipped_samples += self.synth.synthesize(&self.echoes, &mut noise, out);
            rev.echoes += self.echoes.len();
            rev.t_s.push(t);
            rev.encoder_angle_rad.push(theta);
            rev.true_pose.push(pose);
        }
        self.odometer.emit(&self.trajectory, t_end, &mut rev.odometer, &mut rev.truth);
        self.compass.emit(&self.trajectory, t_end, &mut rev.compass);
        self.gps.emit(&self.trajectory, t_end, &mut rev.gps);
        true
    }

    /// The antenna at time `t_s` pointing at encoder angle `theta_rad`.
    fn antenna_at(&self, t_s: f64, theta_rad: f64) -> Antenna {
        let st = self.trajectory.state(t_s);
        let cfg = &self.config;
        let (x, y) = st.pose.transform_point(cfg.mount_x_m, cfg.mount_y_m);
        let (s, c) = st.pose.yaw_rad.sin_cos();
        // Mount offset in the world frame, for the ω × r velocity term.
        let (ox, oy) = (c * cfg.mount_x_m - s * cfg.mount_y_m, s * cfg.mount_x_m + c * cfg.mount_y_m);
        Antenna {
            x_m: x,
            y_m: y,
            z_m: cfg.mount_height_m,
            beam_yaw_rad: st.pose.yaw_rad + theta_rad,
            vx_mps: st.speed_mps * c - st.yaw_rate_radps * oy,
            vy_mps: st.speed_mps * s + st.yaw_rate_radps * ox,
        }
    }

    /// Every static scatterer (x_m, y_m, rcs_m2), for plotting.
    pub fn scene_points(&self) -> Vec<[f64; 3]> {
        let sc = &self.scene.scatterers;
        (0..sc.len()).map(|i| [sc.x_m[i], sc.y_m[i], sc.rcs_m2[i]]).collect()
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn point_scenario(x: f64, rcs: f64) -> Scenario {
        Scenario::from_toml_str(&format!(
            "[scenario]\nduration_s = 2\n[[poles]]\npositions = [[{x}, 0]]\nrcs_m2 = {rcs}\nheight_m = 3\n\
             [trajectory]\nwaypoints = [[0, 0]]\nheading_deg = 90\nduration_s = 2\n\
             [frontend]\nhighpass_order = 0\n"
        ))
        .unwrap()
    }

    #[test]
    fn same_seed_same_beats_and_different_seed_differs() {
        let mk = |seed| {
            let mut s = Simulator::new(point_scenario(30.0, 1.0), seed, RadarConfig::k2pi()).unwrap();
            s.next_revolution().unwrap().beats
        };
        assert_eq!(mk(1), mk(1));
        assert_ne!(mk(1), mk(2));
    }

    #[test]
    fn point_target_peak_at_its_range() {
        let mut s = Simulator::new(point_scenario(42.0, 1.0), 0, RadarConfig::k2pi()).unwrap();
        let rev = s.next_revolution().unwrap();
        assert_eq!(rev.azimuths(), 360);
        // Azimuth 0 looks east, straight at the target: naive DFT peak.
        let n = rev.samples_per_ramp;
        let x: Vec<f64> = rev.beats[..n].iter().map(|&v| v as f64).collect();
        let mut best = (0usize, 0.0f64);
        for kbin in 4..n / 2 {
            let (mut re, mut im) = (0.0, 0.0);
            for (i, &v) in x.iter().enumerate() {
                let w = -std::f64::consts::TAU * (kbin * i) as f64 / n as f64;
                let hann = 0.5 - 0.5 * (std::f64::consts::TAU * i as f64 / n as f64).cos();
                re += v * hann * w.cos();
                im += v * hann * w.sin();
            }
            let p = re * re + im * im;
            if p > best.1 {
                best = (kbin, p);
            }
        }
        let bin_m = 1.0 / (RadarConfig::k2pi().beat_hz_per_m() * n as f64 / RadarConfig::k2pi().sample_rate_hz);
        assert!((best.0 as f64 * bin_m - 42.0).abs() <= 1.0, "peak bin {}", best.0);
        assert_eq!(rev.clipped_samples, 0);
    }

    #[test]
    fn streams_until_the_end() {
        let mut s = Simulator::new(point_scenario(30.0, 1.0), 0, RadarConfig::k2pi()).unwrap();
        assert_eq!(s.revolutions(), 2);
        let a = s.next_revolution().unwrap();
        let b = s.next_revolution().unwrap();
        assert!(s.next_revolution().is_none());
        assert_eq!(a.gps.len(), 1);
        assert_eq!(b.gps.len(), 1);
        assert!((b.t_s[0] - 1.0).abs() < 1e-12);
        assert_eq!(a.odometer.len() + b.odometer.len(), 99);
    }
}
