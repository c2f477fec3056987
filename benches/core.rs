//! Criterion benchmarks of the core, run by `cargo bench` from the workspace root.
//! Workloads follow `../shared/bench/WORKLOADS.md`; each group lives in its own module.

use criterion::{Criterion, criterion_group, criterion_main};

fn bench_config(c: &mut Criterion) {
    c.bench_function("config/validate", |b| {
        let cfg = k2pi_core::RadarConfig::k2pi();
        b.iter(|| cfg.validate())
    });
}

criterion_group!(benches, bench_config);
criterion_main!(benches);
