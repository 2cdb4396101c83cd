//! Order statistics shared by the reports, the benchmarks, the ladder's grading and the
//! FlexDiff study, so that every "median" in the project is the same one.

/// The q-quantile of `v` (0 <= q <= 1) with linear interpolation between order
/// statistics (numpy's default); NaN for no values.
pub fn quantile(v: &[f64], q: f64) -> f64 {
    if v.is_empty() {
        return f64::NAN;
    }
    let mut s = v.to_vec();
    s.sort_by(f64::total_cmp);
    let pos = q.clamp(0.0, 1.0) * (s.len() - 1) as f64;
    let (lo, hi) = (pos.floor() as usize, pos.ceil() as usize);
    s[lo] + (s[hi] - s[lo]) * (pos - lo as f64)
}

/// The median: the middle value, or the mean of the two middle ones; NaN for no values.
pub fn median(v: &[f64]) -> f64 {
    quantile(v, 0.5)
}

/// The median of the values there are; None for no values (where "no figure" must not
/// read as a number).
pub fn median_if_any(v: &[f64]) -> Option<f64> {
    (!v.is_empty()).then(|| median(v))
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn medians_and_quantiles_by_hand() {
        assert_eq!(median(&[3.0, 1.0, 2.0]), 2.0);
        assert_eq!(median(&[4.0, 1.0, 3.0, 2.0]), 2.5);
        assert_eq!(quantile(&[1.0, 2.0, 3.0, 4.0, 5.0], 0.25), 2.0);
        assert_eq!(quantile(&[0.0, 10.0], 0.85), 8.5);
        assert!(median(&[]).is_nan());
        assert_eq!(median_if_any(&[1.0, 5.0]), Some(3.0));
        assert_eq!(median_if_any(&[]), None);
    }
}
