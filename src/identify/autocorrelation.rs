//! How correlated the fit's residuals are in time: the zero-phase filter,
//! the camera and whatever the model gets wrong make neighbouring frames'
//! residuals alike, so there are fewer independent samples than frames and
//! `s^2 (J^T J)^-1` alone is too small (it covered the truth in 18 % of fits
//! for c where it claims 68 %, `tests/identify_coverage.rs`).

/// The integrated autocorrelation time of `x` [samples], summed over
/// Sokal's self-consistent window (up to the first lag `k >= 5 tau`); at
/// least 1.
pub fn integrated_time(x: &[f64]) -> f64 {
    let n = x.len();
    let mean = x.iter().sum::<f64>() / n as f64;
    let var = x.iter().map(|v| (v - mean).powi(2)).sum::<f64>() / n as f64;
    if n < 4 || var <= 0.0 {
        return 1.0;
    }
    let rho = |k: usize| (0..n - k).map(|i| (x[i] - mean) * (x[i + k] - mean)).sum::<f64>() / (n as f64 * var);
    let mut tau = 1.0;
    for k in 1..n / 2 {
        tau += 2.0 * rho(k);
        if k as f64 >= 5.0 * tau {
            break;
        }
    }
    tau.max(1.0)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn white_noise_has_an_autocorrelation_time_of_about_one() {
        let mut s = 1u64;
        let x: Vec<f64> = (0..5000)
            .map(|_| {
                s = s.wrapping_mul(6364136223846793005).wrapping_add(1442695040888963407);
                (s >> 11) as f64 / (1u64 << 53) as f64 - 0.5
            })
            .collect();
        let tau = integrated_time(&x);
        assert!((tau - 1.0).abs() < 0.2, "{tau}");
    }
}
