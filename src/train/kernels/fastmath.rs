//! Branch-free f32 exp, sigmoid and tanh that LLVM vectorises inside the fused kernels
//! (libm's scalar calls would cost more than the arithmetic around them).

/// exp(x) for x <= 0, branch-free so that it vectorises: Cody-Waite range reduction and
/// a degree-6 polynomial (`exp_reduced`; within 4e-7 of libm's expf), flushed to 0 below
/// -87 where f32 underflows anyway.
#[inline(always)]
pub fn fast_exp(x: f32) -> f32 {
    let xc = x.max(-87.0);
    let (k, r) = reduce(xc);
    let p = exp_reduced(r);
    // SAFETY: k is a whole number in [-126, 0] (x is clamped to [-87, 0]), so the
    // conversion is exact; `as` would add NaN and range checks that stop vectorisation.
    let ki: i32 = unsafe { k.to_int_unchecked() };
    let scale = f32::from_bits(((ki + 127) as u32) << 23);
    let y = p * scale;
    if x < -87.0 { 0.0 } else { y }
}

/// x = k ln2 + r with k whole and |r| <= ln2 / 2 (ln2 in two parts, so r is exact).
#[inline(always)]
fn reduce(x: f32) -> (f32, f32) {
    const LOG2E: f32 = std::f32::consts::LOG2_E;
    const LN2_HI: f32 = 0.693_359_4;
    const LN2_LO: f32 = -2.121_944_4e-4;
    let k = (x * LOG2E).round_ties_even();
    (k, (-k).mul_add(LN2_LO, (-k).mul_add(LN2_HI, x)))
}

/// exp(r) on |r| <= ln2/2: a degree-6 polynomial in Horner form, fitted here for relative
/// error (1.9e-9 in exact arithmetic, below 1e-7 in f32: a degree-7 one is no closer in
/// f32 and costs one more multiply-add per exp).
#[inline(always)]
fn exp_reduced(r: f32) -> f32 {
    let p = 1.383_684_6e-3f32;
    let p = p.mul_add(r, 8.374_816e-3);
    let p = p.mul_add(r, 4.166_822_5e-2);
    let p = p.mul_add(r, 1.666_642e-1);
    let p = p.mul_add(r, 4.999_999e-1);
    let p = p.mul_add(r, 1.0);
    p.mul_add(r, 1.0)
}

/// Lanes of a block: one AVX-512 register of f32.
pub const LANES: usize = 16;

/// exp over a block of lanes, x <= 0 (what elu needs). The kernels take the
/// implementation as a type parameter: `PortableExp` is `fast_exp` per lane (LLVM
/// vectorises it for any target), `Avx512Exp` scales by 2^k with one `vscalefps`
/// instead of building 2^k's bits and checking for underflow, some 6 instructions fewer
/// of the ~18 that an exp costs.
pub trait ExpLanes {
    /// # Safety
    /// The CPU has the instructions the implementation uses.
    unsafe fn exp_lanes(x: [f32; LANES]) -> [f32; LANES];
}

/// `fast_exp` lane by lane.
pub struct PortableExp;

impl ExpLanes for PortableExp {
    #[inline(always)]
    unsafe fn exp_lanes(x: [f32; LANES]) -> [f32; LANES] {
        x.map(fast_exp)
    }
}

/// exp with AVX-512's `vscalefps` (p 2^k without integer arithmetic; underflow gives 0).
#[cfg(target_arch = "x86_64")]
pub struct Avx512Exp;

#[cfg(target_arch = "x86_64")]
impl ExpLanes for Avx512Exp {
    /// Inlined into a function compiled with `avx512f`, this is a handful of zmm
    /// instructions; it agrees with `fast_exp` bit for bit above -87.
    #[inline(always)]
    unsafe fn exp_lanes(x: [f32; LANES]) -> [f32; LANES] {
        use std::arch::x86_64::*;
        // Below -104, exp is 0 in f32; the clamp keeps r (and so p) finite.
        let xc = x.map(|v| v.max(-104.0));
        let mut k = [0f32; LANES];
        let mut p = [0f32; LANES];
        for l in 0..LANES {
            let (kl, r) = reduce(xc[l]);
            k[l] = kl;
            p[l] = exp_reduced(r);
        }
        // SAFETY: [f32; 16] and __m512 have the same size; the caller guarantees avx512f.
        unsafe {
            let y = _mm512_scalef_ps(
                std::mem::transmute::<[f32; LANES], __m512>(p),
                std::mem::transmute::<[f32; LANES], __m512>(k),
            );
            std::mem::transmute::<__m512, [f32; LANES]>(y)
        }
    }
}

/// exp with AVX2 and FMA: `fast_exp`'s steps written as 8-lane instructions, two
/// registers per block. Left to LLVM, `PortableExp` on a 16-lane block came out as
/// scalar code under AVX2 (the CGRPA kernel then cost 8x its AVX-512 time); this agrees
/// with `fast_exp` bit for bit, NaN included.
#[cfg(target_arch = "x86_64")]
pub struct Avx2Exp;

#[cfg(target_arch = "x86_64")]
impl Avx2Exp {
    /// # Safety
    /// The CPU has AVX2 and FMA.
    #[inline(always)]
    unsafe fn exp8(x: std::arch::x86_64::__m256) -> std::arch::x86_64::__m256 {
        use std::arch::x86_64::*;
        // SAFETY: the caller's guarantee (register arithmetic only).
        unsafe {
            let lo = _mm256_set1_ps(-87.0);
            // max(x, -87) takes -87 for a NaN x, as `f32::max` does.
            let xc = _mm256_max_ps(x, lo);
            let k = _mm256_round_ps::<{ _MM_FROUND_TO_NEAREST_INT | _MM_FROUND_NO_EXC }>(
                _mm256_mul_ps(xc, _mm256_set1_ps(std::f32::consts::LOG2_E)),
            );
            let r = _mm256_fnmadd_ps(k, _mm256_set1_ps(0.693_359_4), xc);
            let r = _mm256_fnmadd_ps(k, _mm256_set1_ps(-2.121_944_4e-4), r);
            let mut p = _mm256_set1_ps(1.383_684_6e-3);
            for c in [
                8.374_816e-3,
                4.166_822_5e-2,
                1.666_642e-1,
                4.999_999e-1,
                1.0,
                1.0,
            ] {
                p = _mm256_fmadd_ps(p, r, _mm256_set1_ps(c));
            }
            let ki = _mm256_cvttps_epi32(k);
            let scale = _mm256_castsi256_ps(_mm256_slli_epi32::<23>(_mm256_add_epi32(
                ki,
                _mm256_set1_epi32(127),
            )));
            let y = _mm256_mul_ps(p, scale);
            let under = _mm256_cmp_ps::<_CMP_LT_OQ>(x, lo);
            _mm256_andnot_ps(under, y)
        }
    }
}

#[cfg(target_arch = "x86_64")]
impl ExpLanes for Avx2Exp {
    #[inline(always)]
    unsafe fn exp_lanes(x: [f32; LANES]) -> [f32; LANES] {
        use std::arch::x86_64::*;
        // SAFETY: [f32; 16] is two __m256 side by side; the caller guarantees AVX2+FMA.
        unsafe {
            let [a, b] = std::mem::transmute::<[f32; LANES], [__m256; 2]>(x);
            std::mem::transmute::<[__m256; 2], [f32; LANES]>([Self::exp8(a), Self::exp8(b)])
        }
    }
}

/// The logistic function 1 / (1 + e^-x), from exp of a non-positive argument so that
/// it neither overflows nor loses precision on either tail.
#[inline(always)]
pub fn sigmoid(x: f32) -> f32 {
    let e = fast_exp(-x.abs());
    let s = 1.0 / (1.0 + e);
    if x >= 0.0 { s } else { e * s }
}

/// tanh(x) = sign(x) (1 - e^-2|x|) / (1 + e^-2|x|); absolute error below 1e-6.
#[inline(always)]
pub fn tanh(x: f32) -> f32 {
    let e = fast_exp(-2.0 * x.abs());
    ((1.0 - e) / (1.0 + e)).copysign(x)
}

/// elu(pre) and elu'(pre) given ex = exp(min(pre, 0)), branch-free.
#[inline(always)]
pub fn elu_and_slope_from(pre: f32, ex: f32) -> (f32, f32) {
    if pre > 0.0 {
        (pre, 1.0)
    } else {
        (ex - 1.0, ex)
    }
}

/// elu(x) and elu'(x), branch-free.
#[inline(always)]
pub fn elu_and_slope(pre: f32) -> (f32, f32) {
    let ex = fast_exp(pre.min(0.0));
    if pre > 0.0 {
        (pre, 1.0)
    } else {
        (ex - 1.0, ex)
    }
}

/// ln(x) for normal positive x (Cephes' logf: x = m 2^e with m in [sqrt(1/2), sqrt(2)),
/// a degree-9 polynomial in m - 1); within 1e-7 * max(1, |ln x|) of libm.
#[inline(always)]
pub fn fast_ln(x: f32) -> f32 {
    let bits = x.to_bits();
    let mut e = ((bits >> 23) & 0xff) as i32 - 126;
    let mut m = f32::from_bits((bits & 0x807f_ffff) | 0x3f00_0000); // [0.5, 1)
    if m < std::f32::consts::FRAC_1_SQRT_2 {
        e -= 1;
        m = m + m - 1.0;
    } else {
        m -= 1.0;
    }
    let z = m * m;
    let mut y = 7.037_683_6e-2f32;
    for c in [
        -1.151_461e-1,
        1.167_699_9e-1,
        -1.242_014_1e-1,
        1.424_932_3e-1,
        -1.666_805_8e-1,
        2.000_071_4e-1,
        -2.499_999_4e-1,
        3.333_333e-1,
    ] {
        y = y.mul_add(m, c);
    }
    let ef = e as f32;
    let y = (y * m * z) + ef * -2.121_944_4e-4 - 0.5 * z;
    m + y + ef * 0.693_359_4
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn fast_exp_matches_libm() {
        for i in 0..20_000 {
            let x = -90.0 + i as f32 * 0.0045;
            let (got, want) = (fast_exp(x), x.exp());
            assert!(
                (got - want).abs() <= 4e-7 * want + 1.7e-38,
                "exp({x}) = {got}, libm {want}"
            );
        }
        assert_eq!(fast_exp(0.0), 1.0);
        assert_eq!(fast_exp(-200.0), 0.0);
    }

    #[test]
    fn both_block_exps_match_libm_and_each_other() {
        #[cfg(target_arch = "x86_64")]
        let have_avx512 = crate::train::kernels::simd::Simd::Avx512.available();
        for i in 0..2_000 {
            let x: [f32; LANES] = std::array::from_fn(|l| -110.0 + (i * LANES + l) as f32 * 0.0035);
            // SAFETY: PortableExp uses no special instructions.
            let portable = unsafe { PortableExp::exp_lanes(x) };
            for l in 0..LANES {
                let want = x[l].exp();
                assert!(
                    (portable[l] - want).abs() <= 4e-7 * want + 1.7e-38,
                    "exp({}) = {}, libm {want}",
                    x[l],
                    portable[l]
                );
            }
            #[cfg(target_arch = "x86_64")]
            if have_avx512 {
                // SAFETY: checked above.
                let fast = unsafe { Avx512Exp::exp_lanes(x) };
                for l in 0..LANES {
                    if x[l] >= -87.0 {
                        assert_eq!(fast[l].to_bits(), portable[l].to_bits(), "exp({})", x[l]);
                    } else {
                        assert!(fast[l] <= 1.7e-38, "exp({}) = {}", x[l], fast[l]);
                    }
                }
            }
        }
        #[cfg(target_arch = "x86_64")]
        if have_avx512 {
            // SAFETY: checked above.
            let far = unsafe { Avx512Exp::exp_lanes([-1e30; LANES]) };
            assert_eq!(far, [0.0; LANES]);
        }
    }

    #[test]
    fn the_avx2_exp_is_fast_exp_bit_for_bit() {
        #[cfg(target_arch = "x86_64")]
        {
            if !crate::train::kernels::simd::Simd::Avx2.available() {
                eprintln!("note: this CPU has no AVX2: the AVX2 exp is not tested");
                return;
            }
            let mut specials = [0f32; LANES];
            let odd = [
                f32::NAN,
                f32::NEG_INFINITY,
                -87.0,
                -87.000_01,
                -86.999_99,
                0.0,
                -0.0,
                1e-30,
            ];
            specials[..odd.len()].copy_from_slice(&odd);
            let blocks = (0..4_000)
                .map(|i| std::array::from_fn(|l| -120.0 + (i * LANES + l) as f32 * 0.0019))
                .chain(std::iter::once(specials));
            for x in blocks {
                // SAFETY: checked above.
                let got = unsafe { Avx2Exp::exp_lanes(x) };
                for l in 0..LANES {
                    assert_eq!(got[l].to_bits(), fast_exp(x[l]).to_bits(), "exp({})", x[l]);
                }
            }
        }
    }

    #[test]
    fn fast_ln_matches_libm() {
        let mut x = 1e-30f32;
        while x < 1e30 {
            let (got, want) = (fast_ln(x) as f64, (x as f64).ln());
            assert!(
                (got - want).abs() <= 2e-7 * want.abs().max(1.0),
                "ln({x}) = {got}, want {want}"
            );
            x *= 1.0007;
        }
        assert_eq!(fast_ln(1.0), 0.0);
    }

    #[test]
    fn sigmoid_and_tanh_match_libm() {
        for i in 0..40_000 {
            let x = -100.0 + i as f32 * 0.005;
            let s = 1.0 / (1.0 + (-(x as f64)).exp());
            assert!(
                (sigmoid(x) as f64 - s).abs() <= 1e-6,
                "sigmoid({x}) = {}",
                sigmoid(x)
            );
            let t = (x as f64).tanh();
            assert!(
                (tanh(x) as f64 - t).abs() <= 1e-6,
                "tanh({x}) = {}",
                tanh(x)
            );
        }
        assert_eq!(sigmoid(0.0), 0.5);
        assert_eq!(tanh(0.0), 0.0);
        assert_eq!(sigmoid(-200.0), 0.0);
        assert_eq!(tanh(200.0), 1.0);
    }
}
