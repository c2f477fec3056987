//! A criterion measurement of the calling thread's CPU time (the shared 2-core machine runs
//! other engineers' simulations: the wall clock also counts the time they held the core).
//! Read from `/proc/thread-self/schedstat` (its first field is the thread's run time in ns);
//! no `unsafe`, no extra crate. Linux only: elsewhere it panics at the first reading, which is
//! a benchmark, not library code.
//!
//! Resolution: on this project's machine the value advances at scheduler ticks (4 ms) while
//! the thread runs, so one sample must span many ticks. Benches using this clock keep
//! criterion's samples long (`sample_size(10)` in `slam_step`; `--sample-size 10` on the command
//! line for `slam`, as `scripts/measure.sh` does): with 100 short samples some read zero and
//! criterion stops with "took zero time per iteration".
#![allow(clippy::unwrap_used, clippy::expect_used)] // a benchmark with a broken setup should stop, loudly

use criterion::Throughput;
use criterion::measurement::{Measurement, ValueFormatter};

/// Thread CPU time in nanoseconds.
#[derive(Debug, Clone, Copy, Default)]
pub struct ThreadCpu;

fn thread_cpu_ns() -> u64 {
    let s = std::fs::read_to_string("/proc/thread-self/schedstat").expect("/proc/thread-self/schedstat (Linux)");
    s.split_whitespace().next().and_then(|v| v.parse().ok()).expect("schedstat run time")
}

impl Measurement for ThreadCpu {
    type Intermediate = u64;
    type Value = u64;
    fn start(&self) -> u64 {
        thread_cpu_ns()
    }
    fn end(&self, i: u64) -> u64 {
        thread_cpu_ns().saturating_sub(i)
    }
    fn add(&self, a: &u64, b: &u64) -> u64 {
        a + b
    }
    fn zero(&self) -> u64 {
        0
    }
    fn to_f64(&self, v: &u64) -> f64 {
        *v as f64
    }
    fn formatter(&self) -> &dyn ValueFormatter {
        &CpuFormatter
    }
}

struct CpuFormatter;

impl ValueFormatter for CpuFormatter {
    fn scale_values(&self, typical_ns: f64, values: &mut [f64]) -> &'static str {
        let (div, unit) = if typical_ns < 1e3 {
            (1.0, "ns cpu")
        } else if typical_ns < 1e6 {
            (1e3, "µs cpu")
        } else if typical_ns < 1e9 {
            (1e6, "ms cpu")
        } else {
            (1e9, "s cpu")
        };
        for v in values.iter_mut() {
            *v /= div;
        }
        unit
    }
    fn scale_throughputs(&self, _typical: f64, throughput: &Throughput, values: &mut [f64]) -> &'static str {
        let n = match *throughput {
            Throughput::Bytes(n) | Throughput::BytesDecimal(n) | Throughput::Elements(n) | Throughput::Bits(n) => n as f64,
            Throughput::ElementsAndBytes { elements, .. } => elements as f64,
        };
        for v in values.iter_mut() {
            *v = n * 1e9 / *v;
        }
        "/s cpu"
    }
    fn scale_for_machines(&self, _values: &mut [f64]) -> &'static str {
        "ns cpu"
    }
}
