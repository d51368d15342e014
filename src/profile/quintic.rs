//! The quintic Hermite pieces of a [`super::SampledProfile`], precomputed.
//!
//! Why: a profile is read at every right-hand-side evaluation of every
//! integration (a campaign's checks, observers and predictions), and its
//! binary search, its coefficients and three divisions per reading were a
//! fifth of a campaign's time. Here the coefficients and `1/h` are made
//! once, and on a uniform grid (every plan's) the interval is found by a
//! multiplication and at most a step either way.

use super::ProfilePoint;

/// The pieces between consecutive knots.
#[derive(Debug, Clone, PartialEq)]
pub(super) struct Pieces {
    /// `[c0, ..., c5]` of `p(s) = sum c_k s^k` [m], `s = (t - t_i) / h_i` in [0, 1].
    coeffs: Vec<[f64; 6]>,
    /// `1 / h_i` [1/s].
    inv_h_per_s: Vec<f64>,
    /// Intervals per second when the knots are uniform (to 1e-9 of a step).
    uniform_per_s: Option<f64>,
}

impl Pieces {
    /// The pieces through knots `t_s` (at least two, increasing) with
    /// values, slopes and curvatures at each.
    pub(super) fn new(t_s: &[f64], l1_m: &[f64], l1dot_mps: &[f64], l1ddot_mps2: &[f64]) -> Self {
        let n = t_s.len() - 1;
        let coeffs = (0..n)
            .map(|i| {
                let h = t_s[i + 1] - t_s[i];
                hermite(
                    (l1_m[i], l1_m[i + 1]),
                    (l1dot_mps[i] * h, l1dot_mps[i + 1] * h),
                    (l1ddot_mps2[i] * h * h, l1ddot_mps2[i + 1] * h * h),
                )
            })
            .collect();
        let step = t_s[n] / n as f64;
        let uniform = t_s
            .iter()
            .enumerate()
            .all(|(k, &t)| (t - k as f64 * step).abs() <= 1e-9 * step);
        Self {
            coeffs,
            inv_h_per_s: t_s.windows(2).map(|w| 1.0 / (w[1] - w[0])).collect(),
            uniform_per_s: uniform.then(|| n as f64 / t_s[n]),
        }
    }

    /// The interval holding `t` (clamped to the profile): the last knot at or
    /// before t, and the first interval before the first knot.
    pub(super) fn interval(&self, t_s: &[f64], t: f64) -> usize {
        let last = self.coeffs.len() - 1;
        let Some(rate) = self.uniform_per_s else {
            return t_s.partition_point(|&k| k <= t).clamp(1, last + 1) - 1;
        };
        let mut i = ((t * rate).floor().max(0.0) as usize).min(last);
        while i < last && t_s[i + 1] <= t {
            i += 1;
        }
        while i > 0 && t_s[i] > t {
            i -= 1;
        }
        i
    }

    /// The profile at `t` in interval `i`, which starts at `t_i`.
    pub(super) fn at(&self, i: usize, t_i: f64, t: f64) -> ProfilePoint {
        let inv_h = self.inv_h_per_s[i];
        let s = (t - t_i) * inv_h;
        let [c0, c1, c2, c3, c4, c5] = self.coeffs[i];
        let p = c0 + s * (c1 + s * (c2 + s * (c3 + s * (c4 + s * c5))));
        let dp = c1 + s * (2.0 * c2 + s * (3.0 * c3 + s * (4.0 * c4 + s * 5.0 * c5)));
        let ddp = 2.0 * c2 + s * (6.0 * c3 + s * (12.0 * c4 + s * 20.0 * c5));
        ProfilePoint {
            l1_m: p,
            l1dot_mps: dp * inv_h,
            l1ddot_mps2: ddp * inv_h * inv_h,
        }
    }
}

/// The quintic on [0, 1] matching value, slope and curvature `(at 0, at 1)`.
fn hermite((p0, p1): (f64, f64), (v0, v1): (f64, f64), (a0, a1): (f64, f64)) -> [f64; 6] {
    let (c0, c1, c2) = (p0, v0, 0.5 * a0);
    let big_p = p1 - c0 - c1 - c2;
    let big_v = v1 - c1 - 2.0 * c2;
    let big_a = a1 - 2.0 * c2;
    let c3 = 10.0 * big_p - 4.0 * big_v + 0.5 * big_a;
    let c4 = -15.0 * big_p + 7.0 * big_v - big_a;
    let c5 = 6.0 * big_p - 3.0 * big_v + 0.5 * big_a;
    [c0, c1, c2, c3, c4, c5]
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn the_uniform_lookup_finds_the_interval_the_search_finds() {
        // Knots as a plan makes them (tf k / N), read at knots, between and
        // outside: the same interval as the binary search.
        let n = 37;
        let tf = 13.7;
        let t: Vec<f64> = (0..=n).map(|k| tf * k as f64 / n as f64).collect();
        let zeros = vec![0.0; n + 1];
        let pieces = Pieces::new(&t, &zeros, &zeros, &zeros);
        assert!(pieces.uniform_per_s.is_some());
        let searched = |x: f64| t.partition_point(|&k| k <= x).clamp(1, n) - 1;
        let mut probes: Vec<f64> = t
            .iter()
            .flat_map(|&k| [k, k.next_down(), k.next_up(), k + 1e-3])
            .collect();
        probes.extend([-1.0, 0.0, tf, tf * 2.0]);
        for x in probes {
            assert_eq!(pieces.interval(&t, x), searched(x), "at t = {x}");
        }
        let uneven = [0.0, 0.1, 0.5, 2.0];
        let p = Pieces::new(&uneven, &[0.0; 4], &[0.0; 4], &[0.0; 4]);
        assert!(p.uniform_per_s.is_none());
        assert_eq!(p.interval(&uneven, 0.3), 1);
    }

    #[test]
    fn a_piece_matches_its_knots() {
        let c = hermite((1.0, 2.0), (0.5, -0.25), (0.1, 0.3));
        let pieces = Pieces {
            coeffs: vec![c],
            inv_h_per_s: vec![1.0],
            uniform_per_s: None,
        };
        let (a, b) = (pieces.at(0, 0.0, 0.0), pieces.at(0, 0.0, 1.0));
        assert!(
            (a.l1_m - 1.0).abs() < 1e-15 && (a.l1dot_mps - 0.5).abs() < 1e-15 && (a.l1ddot_mps2 - 0.1).abs() < 1e-15
        );
        assert!(
            (b.l1_m - 2.0).abs() < 1e-14 && (b.l1dot_mps + 0.25).abs() < 1e-14 && (b.l1ddot_mps2 - 0.3).abs() < 1e-13
        );
    }
}
