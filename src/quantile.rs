//! Quantiles, the one rule the project reports them by: the nearest rank,
//! `sorted[round((n - 1) q)]` (so q = 0 is the least, q = 1 the greatest and
//! q = 0.5 the median of an odd count). Timing figures, campaign spreads and
//! colour thresholds all go through here.

/// The `q`-quantile (0 ≤ q ≤ 1) of `sorted` (ascending); `None` when empty.
pub fn quantile<T: Copy>(sorted: &[T], q: f64) -> Option<T> {
    let last = sorted.len().checked_sub(1)?;
    let k = (last as f64 * q.clamp(0.0, 1.0)).round() as usize;
    sorted.get(k.min(last)).copied()
}

/// The quantiles `qs` of `values`, sorted here (NaN last).
pub fn quantiles<const N: usize>(values: impl IntoIterator<Item = f64>, qs: [f64; N]) -> [Option<f64>; N] {
    let mut v: Vec<f64> = values.into_iter().collect();
    v.sort_by(f64::total_cmp);
    qs.map(|q| quantile(&v, q))
}

/// Median, p99 and maximum of `values`: the project's timing triple.
pub fn p50_p99_max(values: impl IntoIterator<Item = f64>) -> [Option<f64>; 3] {
    quantiles(values, [0.5, 0.99, 1.0])
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn nearest_rank_with_rounding() {
        let v: Vec<f64> = (0..=100).map(f64::from).collect();
        assert_eq!(quantile(&v, 0.5), Some(50.0));
        assert_eq!(quantile(&v, 0.994), Some(99.0));
        assert_eq!(quantile(&v, 0.996), Some(100.0), "rounds, not truncates");
        assert_eq!(quantile(&[1u8, 2, 3, 4], 0.5), Some(3), "round((4 - 1) 0.5) = 2");
        assert_eq!(quantile::<f64>(&[], 0.5), None);
        assert_eq!(p50_p99_max([3.0, 1.0, 2.0]), [Some(2.0), Some(3.0), Some(3.0)]);
    }
}
