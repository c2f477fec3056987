//! Criterion benchmarks: the simulator. Run by `cargo bench` from the workspace root
//! (e.g. `cargo bench --bench sim -- --warm-up-time 1 --measurement-time 3`).
//!
//! - `sim/park_revolution`: one whole revolution of the `park` scenario (360 azimuths ×
//!   2 ramps × 512 samples, scene culling, occlusion, synthesis, receiver noise, ADC,
//!   sensors), streamed into a reused `Revolution`. The target is ≤ 1 s (real time).
//! - `sim/street_revolution`, `sim/field_revolution`: the same for the other scenes.
//! - `sim/synthesize_azimuth_300`: the beat synthesis of one azimuth with 300 echoes.
#![allow(clippy::unwrap_used, clippy::expect_used)] // a benchmark with a broken setup should stop, loudly

use criterion::{Criterion, criterion_group, criterion_main};
use k2pi_core::RadarConfig;
use k2pi_core::rng::Rng;
use k2pi_core::sim::Simulator;
use k2pi_core::sim::Revolution;
use k2pi_core::sim::beat::{BeatSynth, Echo};
use k2pi_core::sim::scenario::FrontendSpec;
use std::hint::black_box;

fn revolutions(c: &mut Criterion) {
    for name in ["park", "street", "field"] {
        let mut sim = Simulator::builtin(name, 0).expect("built-in scenario");
        // Skip the start (the vehicle at rest at the edge of the scene).
        let mut rev = Revolution::default();
        for _ in 0..20 {
            sim.next_revolution_into(&mut rev);
        }
        let fresh = sim.clone();
        c.bench_function(&format!("sim/{name}_revolution"), |b| {
            b.iter(|| {
                if !sim.next_revolution_into(&mut rev) {
                    sim = fresh.clone();
                    sim.next_revolution_into(&mut rev);
                }
                black_box(rev.beats[0])
            })
        });
    }
}

fn synthesis(c: &mut Criterion) {
    let cfg = RadarConfig::k2pi();
    let mut synth = BeatSynth::new(&cfg, &FrontendSpec::default(), 0.3).expect("valid config");
    let mut rng = Rng::new(1);
    let echoes: Vec<Echo> = (0..300)
        .map(|_| Echo {
            amp_lsb: rng.uniform_range(1.0, 100.0),
            range_m: rng.uniform_range(3.0, 100.0),
            radial_velocity_mps: rng.uniform_range(-4.0, 4.0),
            phase_rad: rng.uniform() * std::f64::consts::TAU,
        })
        .collect();
    let mut out = vec![0i16; 2 * cfg.samples_per_ramp];
    let mut noise = Rng::new(2);
    c.bench_function("sim/synthesize_azimuth_300", |b| {
        b.iter(|| black_box(synth.synthesize(&echoes, &mut noise, &mut out)))
    });
}

criterion_group!(benches, revolutions, synthesis);
criterion_main!(benches);
