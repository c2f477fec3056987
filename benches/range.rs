//! Criterion benchmarks: range. Run by `cargo bench` from the workspace root; workloads
//! follow `../shared/bench/WORKLOADS.md`.

use criterion::{Criterion, criterion_group, criterion_main};

fn placeholder(c: &mut Criterion) {
    // Replaced by the range workloads as the module lands.
    c.bench_function("range/config_validate", |b| {
        let cfg = k2pi_core::RadarConfig::k2pi();
        b.iter(|| cfg.validate())
    });
}

criterion_group!(benches, placeholder);
criterion_main!(benches);
