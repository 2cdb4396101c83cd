//! Branch-free f32 exp, sigmoid and tanh that LLVM vectorises inside the fused kernels
//! (libm's scalar calls would cost more than the arithmetic around them).

/// exp(x) for x <= 0, branch-free so that it vectorises: Cody-Waite range reduction and
/// Cephes' degree-7 polynomial (within 4e-7 of libm's expf),
/// flushed to 0 below -87 where f32 underflows anyway.
#[inline(always)]
pub fn fast_exp(x: f32) -> f32 {
    const LOG2E: f32 = std::f32::consts::LOG2_E;
    const LN2_HI: f32 = 0.693_359_4;
    const LN2_LO: f32 = -2.121_944_4e-4;
    let xc = x.max(-87.0);
    let k = (xc * LOG2E).round_ties_even();
    let r = (-k).mul_add(LN2_LO, (-k).mul_add(LN2_HI, xc));
    // exp(r) on |r| <= ln2/2 (Cephes' expf coefficients).
    let r2 = r * r;
    let poly = 1.987_569_2e-4f32;
    let poly = poly.mul_add(r, 1.398_199_9e-3);
    let poly = poly.mul_add(r, 8.333_452e-3);
    let poly = poly.mul_add(r, 4.166_579_6e-2);
    let poly = poly.mul_add(r, 1.666_666_5e-1);
    let poly = poly.mul_add(r, 0.5);
    let p = poly.mul_add(r2, r) + 1.0;
    // SAFETY: k is a whole number in [-126, 0] (x is clamped to [-87, 0]), so the
    // conversion is exact; `as` would add NaN and range checks that stop vectorisation.
    let ki: i32 = unsafe { k.to_int_unchecked() };
    let scale = f32::from_bits(((ki + 127) as u32) << 23);
    let y = p * scale;
    if x < -87.0 { 0.0 } else { y }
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
