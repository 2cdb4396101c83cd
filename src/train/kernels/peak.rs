//! How fast one core multiplies and adds at most: independent fused multiply-add chains
//! on a SIMD path, so that nothing but the FMA units limits them. Every GEMM on this CPU
//! runs under this rate, so a training step's arithmetic at it is a floor no
//! implementation of the step goes below (`clmarl bench learner`).

use super::simd::{self, Simd};
use std::time::Instant;

/// `N` accumulators, each a chain of `a = a * b + c`: enough independent chains to cover
/// the FMA latency on both units (12 registers of the path's width). Returns their sum
/// so that the work is kept.
#[inline(always)]
fn chains<const N: usize>(iters: u64) -> f32 {
    let mut acc = [0f32; N];
    for (i, a) in acc.iter_mut().enumerate() {
        *a = i as f32;
    }
    let (b, c) = (
        std::hint::black_box(0.999_999f32),
        std::hint::black_box(1e-7f32),
    );
    for _ in 0..iters {
        for a in acc.iter_mut() {
            *a = a.mul_add(b, c);
        }
    }
    acc.iter().sum()
}

#[cfg(target_arch = "x86_64")]
#[target_feature(enable = "avx512f,avx2,fma")]
fn chains_avx512(iters: u64) -> f32 {
    chains::<{ 12 * 16 }>(iters)
}

#[cfg(target_arch = "x86_64")]
#[target_feature(enable = "avx2,fma")]
fn chains_avx2(iters: u64) -> f32 {
    chains::<{ 12 * 8 }>(iters)
}

/// Lanes the path's chains hold, and the chains run `iters` times.
fn run(path: Simd, iters: u64) -> (usize, f32) {
    match path {
        // SAFETY: `peak_gflops` runs only a path the CPU has (`Simd::available`).
        #[cfg(target_arch = "x86_64")]
        Simd::Avx512 => (12 * 16, unsafe { chains_avx512(iters) }),
        // SAFETY: as above.
        #[cfg(target_arch = "x86_64")]
        Simd::Avx2 => (12 * 8, unsafe { chains_avx2(iters) }),
        // Without FMA instructions `mul_add` is a library call: the rate of that.
        _ => (8, chains::<8>(iters)),
    }
}

/// The single-core multiply-add rate of `path` (GFLOP/s, two per multiply-add), the best
/// of a few runs of about `seconds` in all, or None where the CPU lacks the path.
pub fn peak_gflops(path: Simd, seconds: f64) -> Option<f64> {
    if !path.available() {
        return None;
    }
    // Calibrate to about a tenth of the time per run.
    let mut iters = 1u64 << 14;
    loop {
        let start = Instant::now();
        std::hint::black_box(run(path, iters));
        if start.elapsed().as_secs_f64() > seconds / 10.0 || iters > 1 << 40 {
            break;
        }
        iters *= 2;
    }
    let mut best = 0f64;
    for _ in 0..5 {
        let start = Instant::now();
        let (lanes, sum) = run(path, iters);
        std::hint::black_box(sum);
        let s = start.elapsed().as_secs_f64();
        best = best.max(2.0 * lanes as f64 * iters as f64 / s / 1e9);
    }
    Some(best)
}

/// The rate of the path the kernels run on (`simd::active`).
pub fn active_peak_gflops(seconds: f64) -> f64 {
    peak_gflops(simd::active(), seconds).expect("the active path is one the CPU has")
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn chains_compute_what_they_say() {
        // One step of each chain: a_i = i * b + c.
        let (b, c) = (0.999_999f32, 1e-7f32);
        let expected: f32 = (0..8).map(|i| (i as f32).mul_add(b, c)).sum();
        assert_eq!(chains::<8>(1), expected);
    }

    /// Each path's vector chains give the plain code's sums bit for bit (a fused
    /// multiply-add rounds once, in the instruction as in the library call), so the rate
    /// counts real multiply-adds.
    #[test]
    fn every_path_runs_the_same_chains() {
        for path in Simd::ALL {
            if !path.available() {
                eprintln!("skipped: this CPU has no {path} path");
                assert_eq!(peak_gflops(path, 0.01), None);
                continue;
            }
            let (lanes, sum) = run(path, 5);
            let plain = match lanes {
                8 => chains::<8>(5),
                96 => chains::<96>(5),
                192 => chains::<192>(5),
                other => panic!("unexpected lane count {other}"),
            };
            assert_eq!(sum, plain, "{path}");
            assert!(peak_gflops(path, 0.01).is_some_and(|r| r > 0.0));
        }
    }
}
