//! Criterion benchmarks: slam. Run by `cargo bench` from the workspace root; workloads
//! follow `../shared/bench/WORKLOADS.md`.

use criterion::{Criterion, criterion_group, criterion_main};

fn placeholder(c: &mut Criterion) {
    // Replaced by the slam workloads as the module lands.
    c.bench_function("slam/config_validate", |b| {
        let cfg = k2pi_core::RadarConfig::k2pi();
        b.iter(|| cfg.validate())
    });
}

criterion_group!(benches, placeholder);
criterion_main!(benches);
