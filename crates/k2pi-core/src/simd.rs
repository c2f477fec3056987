//! Runtime CPU dispatch: run a hot loop compiled for the widest instruction set the CPU has.
//!
//! The wheel and the crate are built for baseline x86-64 (SSE2), so they run on any x86-64
//! machine; there are no `target-cpu` flags. A hot loop wrapped in [`dispatch`] is compiled
//! three times — baseline, x86-64-v3 (AVX2, FMA) and x86-64-v4 (AVX-512) — and the version for
//! the best level this CPU supports runs (detected once, via CPUID, by the `pulp` crate, which
//! owns the `unsafe` of calling a `#[target_feature]` function; this crate has none).
//!
//! # The results are the same bit for bit on every level
//! A wider register only changes how many lanes run at once:
//! - Rust never contracts a multiply and an add into an FMA on its own (no fast-math), so
//!   enabling FMA changes no rounding; an explicit `mul_add` is correctly rounded everywhere.
//! - LLVM does not reassociate floating-point reductions; where a sum is vectorised, its order
//!   is fixed in the source (explicit lane arrays), not by the register width.
//! - Library calls (`sqrt`, `atan2`, `exp`, rustfft, matrixmultiply) are the same functions on
//!   every level (the FFT and the matrix product do their own dispatch, level-independent in
//!   value).
//!
//! The tests run kernels at [`SimdLevel::Baseline`] and at the detected level and compare bits.
//!
//! # Writing a kernel: everything `#[inline(always)]`
//! The wide instructions apply only to code inlined into the `#[target_feature]` function
//! that [`dispatch`] calls. A plain closure does not do: its body is a function of its own,
//! called from each level's version, and LLVM does not inline a large body called from three
//! places (measured: objdump showed pulp's function tail-calling the closure, and nothing sped
//! up). Two forms are inlined for certain:
//! - a struct holding the arguments, with [`Kernel::run`] marked `#[inline(always)]`;
//! - [`dispatch_inline`] of a closure that carries `#[inline(always)]` itself (the attribute
//!   is accepted on a closure passed as an argument).
//!
//! The helper functions the kernel calls must be `#[inline(always)]` too. Small iterator
//! closures inside are inlined anyway, but a closure bound with `let` cannot carry the
//! attribute on stable and can fall out of line after an unrelated change (seen with the
//! image stage's FIR row closure): make such a helper a function. Check with `objdump -d` for `ymm`/`zmm` registers in
//! `pulp::x86::v4::V4::vectorize::imp` (not a bare `jmp`), or by timing `K2PI_SIMD=baseline`
//! against the default.
//!
//! ```
//! use k2pi_core::simd::{dispatch, Kernel};
//! struct Scale<'a> { x: &'a mut [f32], k: f32 }
//! impl Kernel for Scale<'_> {
//!     type Output = ();
//!     #[inline(always)]
//!     fn run(self) {
//!         for v in self.x.iter_mut() { *v *= self.k; }
//!     }
//! }
//! let mut x = vec![1.0f32; 100];
//! dispatch(Scale { x: &mut x, k: 2.0 });
//! assert_eq!(x[99], 2.0);
//! // The same loop as an inline closure:
//! k2pi_core::simd::dispatch_inline(
//!     #[inline(always)]
//!     || x.iter_mut().for_each(|v| *v *= 2.0),
//! );
//! assert_eq!(x[99], 4.0);
//! ```
//!
//! # Choosing the level
//! [`SimdLevel::detected`] is what the CPU supports. The environment variable
//! `K2PI_SIMD=baseline|v3|v4`, read once, caps it for the whole process (to reproduce or
//! compare a run); [`with_max_level`] caps it for one thread for the length of a closure.

use std::cell::Cell;
use std::fmt;
use std::sync::OnceLock;

/// An instruction-set level a dispatched kernel can run at, in increasing order.
#[derive(Debug, Clone, Copy, PartialEq, Eq, PartialOrd, Ord, Hash)]
pub enum SimdLevel {
    /// Baseline x86-64 (SSE2), or the portable scalar code on other architectures.
    Baseline,
    /// x86-64-v3: AVX, AVX2, FMA, BMI1/2, F16C, LZCNT, MOVBE.
    X86V3,
    /// x86-64-v4: x86-64-v3 plus AVX-512 F/BW/CD/DQ/VL.
    X86V4,
}

impl SimdLevel {
    /// Every level, lowest first.
    pub const ALL: [SimdLevel; 3] = [SimdLevel::Baseline, SimdLevel::X86V3, SimdLevel::X86V4];

    /// The name used by `K2PI_SIMD` and by [`fmt::Display`]: `baseline`, `v3` or `v4`.
    pub fn name(self) -> &'static str {
        match self {
            SimdLevel::Baseline => "baseline",
            SimdLevel::X86V3 => "v3",
            SimdLevel::X86V4 => "v4",
        }
    }

    /// Parses a [`SimdLevel::name`].
    pub fn from_name(name: &str) -> Option<SimdLevel> {
        SimdLevel::ALL.into_iter().find(|l| l.name() == name.trim())
    }

    /// The best level this CPU supports (detected once).
    pub fn detected() -> SimdLevel {
        static DETECTED: OnceLock<SimdLevel> = OnceLock::new();
        *DETECTED.get_or_init(|| match pulp::Arch::new() {
            #[cfg(target_arch = "x86_64")]
            pulp::Arch::V4(_) => SimdLevel::X86V4,
            #[cfg(target_arch = "x86_64")]
            pulp::Arch::V3(_) => SimdLevel::X86V3,
            #[allow(unreachable_patterns)]
            _ => SimdLevel::Baseline,
        })
    }
}

impl fmt::Display for SimdLevel {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        f.write_str(self.name())
    }
}

/// The process-wide cap from `K2PI_SIMD` (read once; unset or unknown means no cap; an
/// unknown value is reported by [`process_cap_error`] rather than silently ignored).
fn process_cap() -> SimdLevel {
    *process_cap_and_error().0
}

fn process_cap_and_error() -> (&'static SimdLevel, Option<&'static str>) {
    static CAP: OnceLock<(SimdLevel, Option<String>)> = OnceLock::new();
    let (level, err) = CAP.get_or_init(|| match std::env::var("K2PI_SIMD") {
        Err(_) => (SimdLevel::X86V4, None),
        Ok(v) if v.trim().is_empty() => (SimdLevel::X86V4, None),
        Ok(v) => match SimdLevel::from_name(&v) {
            Some(level) => (level, None),
            None => (
                SimdLevel::X86V4,
                Some(format!("K2PI_SIMD = '{v}' is not one of baseline, v3, v4; it is ignored")),
            ),
        },
    });
    (level, err.as_deref())
}

/// The message for a `K2PI_SIMD` value that is not a level name, if it was set to one.
pub fn process_cap_error() -> Option<&'static str> {
    process_cap_and_error().1
}

thread_local! {
    static THREAD_CAP: Cell<SimdLevel> = const { Cell::new(SimdLevel::X86V4) };
}

/// The level [`dispatch`] uses on this thread now: the detected level, capped by `K2PI_SIMD`
/// and by any enclosing [`with_max_level`].
pub fn current_level() -> SimdLevel {
    SimdLevel::detected().min(process_cap()).min(THREAD_CAP.with(Cell::get))
}

/// Runs `f` with dispatched kernels on this thread capped at `level` (restored afterwards,
/// also on unwinding). Nested calls can only lower the cap.
pub fn with_max_level<R>(level: SimdLevel, f: impl FnOnce() -> R) -> R {
    struct Restore(SimdLevel);
    impl Drop for Restore {
        fn drop(&mut self) {
            THREAD_CAP.with(|c| c.set(self.0));
        }
    }
    let previous = THREAD_CAP.with(|c| c.replace(c.get().min(level)));
    let _restore = Restore(previous);
    f()
}

/// A hot loop to run at the best level: a struct with its arguments. Mark `run`
/// `#[inline(always)]` (see the module docs: without it the loop stays baseline code).
pub trait Kernel {
    /// What the loop returns.
    type Output;
    /// The loop itself.
    fn run(self) -> Self::Output;
}

/// Adapts a [`Kernel`] to pulp's entry point; every link of the chain is `inline(always)`.
struct Run<K>(K);

impl<K: Kernel> pulp::NullaryFnOnce for Run<K> {
    type Output = K::Output;

    #[inline(always)]
    fn call(self) -> K::Output {
        self.0.run()
    }
}

/// A closure as a [`Kernel`] (see [`dispatch_inline`]).
#[derive(Debug)]
pub struct InlineKernel<F>(pub F);

impl<R, F: FnOnce() -> R> Kernel for InlineKernel<F> {
    type Output = R;

    #[inline(always)]
    fn run(self) -> R {
        (self.0)()
    }
}

/// Runs the closure `f` compiled for [`current_level`]. Give the closure `#[inline(always)]`
/// (`dispatch_inline(#[inline(always)] || ...)`): without it the body stays baseline code.
#[inline(always)]
pub fn dispatch_inline<R>(f: impl FnOnce() -> R) -> R {
    dispatch(InlineKernel(f))
}

/// Runs `kernel` compiled for [`current_level`].
#[inline(always)]
pub fn dispatch<K: Kernel>(kernel: K) -> K::Output {
    match current_level() {
        SimdLevel::Baseline => kernel.run(),
        #[cfg(target_arch = "x86_64")]
        SimdLevel::X86V3 => match pulp::x86::V3::try_new() {
            Some(simd) => simd.vectorize(Run(kernel)),
            None => kernel.run(),
        },
        #[cfg(target_arch = "x86_64")]
        SimdLevel::X86V4 => match pulp::x86::V4::try_new() {
            Some(simd) => simd.vectorize(Run(kernel)),
            None => kernel.run(),
        },
        #[cfg(not(target_arch = "x86_64"))]
        _ => kernel.run(),
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    struct Products<'a> {
        a: &'a [f32],
        b: &'a [f32],
    }

    impl Kernel for Products<'_> {
        type Output = Vec<f32>;
        #[inline(always)]
        fn run(self) -> Vec<f32> {
            kernel(self.a, self.b)
        }
    }

    #[inline(always)]
    fn kernel(a: &[f32], b: &[f32]) -> Vec<f32> {
        // Lane-wise products and an 8-lane sum whose order the source fixes.
        let mut lanes = [0.0f32; 8];
        let mut out = Vec::with_capacity(a.len());
        for (ca, cb) in a.chunks(8).zip(b.chunks(8)) {
            for (k, (x, y)) in ca.iter().zip(cb).enumerate() {
                lanes[k] += x * y;
                out.push((x * 1.000_1 + y).sqrt() * y - x);
            }
        }
        out.push(lanes.iter().sum());
        out
    }

    #[test]
    fn every_level_gives_the_same_bits() {
        let a: Vec<f32> = (0..1003).map(|i| ((i * 37 % 101) as f32).sin().abs() * 3.0).collect();
        let b: Vec<f32> = (0..1003).map(|i| ((i * 11 % 97) as f32).cos().abs() + 0.5).collect();
        let reference = with_max_level(SimdLevel::Baseline, || dispatch(Products { a: &a, b: &b }));
        for level in SimdLevel::ALL {
            let got = with_max_level(level, || dispatch(Products { a: &a, b: &b }));
            let same = got.iter().zip(&reference).all(|(x, y)| x.to_bits() == y.to_bits());
            assert!(same, "level {level} differs from baseline");
            let got = with_max_level(level, || dispatch_inline(#[inline(always)] || kernel(&a, &b)));
            let same = got.iter().zip(&reference).all(|(x, y)| x.to_bits() == y.to_bits());
            assert!(same, "level {level} differs from baseline (inline closure)");
        }
    }

    #[test]
    fn caps_nest_and_restore() {
        let outer = current_level();
        with_max_level(SimdLevel::X86V3, || {
            assert!(current_level() <= SimdLevel::X86V3);
            with_max_level(SimdLevel::X86V4, || assert!(current_level() <= SimdLevel::X86V3));
            with_max_level(SimdLevel::Baseline, || assert_eq!(current_level(), SimdLevel::Baseline));
        });
        assert_eq!(current_level(), outer);
    }

    #[test]
    fn names_round_trip() {
        for level in SimdLevel::ALL {
            assert_eq!(SimdLevel::from_name(level.name()), Some(level));
        }
        assert_eq!(SimdLevel::from_name("avx9"), None);
    }
}
