//! A profile sampled at knots, read from CSV, and interpolated smoothly.
//!
//! Columns: `t_s,L1_m` and optionally `L1dot_mps`, `L1ddot_mps2`; other
//! columns (a planner's angles, say) are allowed and not used. Between knots
//! the profile is a quintic Hermite polynomial matching L1, L1dot and L1ddot
//! at both ends, so L1ddot is continuous. Missing derivatives come from a
//! natural cubic spline: through L1 when neither is given, or through L1dot
//! when only L1ddot is missing.

use std::path::Path;

use super::quintic::Pieces;
use super::{Profile, ProfilePoint};

/// A profile file that cannot be used; `line` counts from 1 (the header).
#[derive(Debug, thiserror::Error)]
pub enum ProfileError {
    /// The file could not be opened or read.
    #[error("{path}: cannot read profile: {source}")]
    Io {
        /// The file.
        path: String,
        /// Why.
        source: std::io::Error,
    },
    /// The content is malformed at a line.
    #[error("{path}:{line}: {reason}")]
    Malformed {
        /// The file.
        path: String,
        /// The offending line (1 is the header).
        line: u64,
        /// What is wrong and what was expected.
        reason: String,
    },
}

/// Knots of a sampled profile, with derivatives at every knot.
#[derive(Debug, Clone, PartialEq)]
pub struct SampledProfile {
    t_s: Vec<f64>,
    l1_m: Vec<f64>,
    l1dot_mps: Vec<f64>,
    l1ddot_mps2: Vec<f64>,
    pieces: Pieces,
}

impl SampledProfile {
    /// Reads a profile CSV and checks it against a tether of length `l_m`.
    pub fn from_csv_path(path: &Path, l_m: f64) -> Result<Self, ProfileError> {
        let name = path.display().to_string();
        let file = std::fs::File::open(path).map_err(|source| ProfileError::Io {
            path: name.clone(),
            source,
        })?;
        Self::from_csv_reader(file, &name, l_m)
    }

    /// Reads a profile CSV from any reader; `origin` names it in errors.
    pub fn from_csv_reader(reader: impl std::io::Read, origin: &str, l_m: f64) -> Result<Self, ProfileError> {
        let bad = |line: u64, reason: String| ProfileError::Malformed {
            path: origin.to_owned(),
            line,
            reason,
        };
        let mut rdr = csv::ReaderBuilder::new()
            .trim(csv::Trim::All)
            .comment(Some(b'#'))
            .from_reader(reader);
        let header = rdr.headers().map_err(|e| bad(1, e.to_string()))?.clone();
        let cols = Columns::of(&header).map_err(|reason| bad(1, reason))?;
        let (mut t, mut l1, mut v, mut a) = (Vec::new(), Vec::new(), Vec::new(), Vec::new());
        let mut last_line = 1;
        for record in rdr.records() {
            let record = record.map_err(|e| {
                let line = e.position().map_or(last_line + 1, |p| p.line());
                bad(line, e.to_string())
            })?;
            let line = record.position().map_or(last_line + 1, |p| p.line());
            last_line = line;
            let field = |i: usize, name: &str| number(&record, i, name).map_err(|reason| bad(line, reason));
            let ti = field(cols.t, "t_s")?;
            let li = field(cols.l1, "L1_m")?;
            check_knot(t.last().copied(), ti, li, l_m).map_err(|reason| bad(line, reason))?;
            t.push(ti);
            l1.push(li);
            if let Some(i) = cols.v {
                v.push(field(i, "L1dot_mps")?);
            }
            if let Some(i) = cols.a {
                a.push(field(i, "L1ddot_mps2")?);
            }
        }
        if t.len() < 2 {
            return Err(bad(
                last_line,
                format!("a profile needs at least 2 rows, found {}", t.len()),
            ));
        }
        let v = cols.v.map(|_| v);
        let a = cols.a.map(|_| a);
        Ok(Self::from_knots(t, l1, v, a))
    }

    /// Builds a profile from knots. `t_s` must start at 0 and increase; missing
    /// derivatives are filled in by natural cubic splines (see the module doc).
    pub fn from_knots(t_s: Vec<f64>, l1_m: Vec<f64>, l1dot: Option<Vec<f64>>, l1ddot: Option<Vec<f64>>) -> Self {
        let (l1dot_mps, l1ddot_mps2) = match (l1dot, l1ddot) {
            (Some(v), Some(a)) => (v, a),
            (Some(v), None) => {
                let (a, _) = natural_spline_derivatives(&t_s, &v);
                (v, a)
            }
            (None, _) => {
                let (v, a) = natural_spline_derivatives(&t_s, &l1_m);
                (v, a)
            }
        };
        let pieces = Pieces::new(&t_s, &l1_m, &l1dot_mps, &l1ddot_mps2);
        Self {
            t_s,
            l1_m,
            l1dot_mps,
            l1ddot_mps2,
            pieces,
        }
    }

    /// The same motion in other units: times multiplied by `time_factor`,
    /// lengths by `length_factor` (the paper's orbit-to-rig replay in
    /// normalised time t / T_orbit and length L1 / L).
    pub fn scaled(&self, time_factor: f64, length_factor: f64) -> Self {
        let v = length_factor / time_factor;
        let a = v / time_factor;
        Self::from_knots(
            self.t_s.iter().map(|t| t * time_factor).collect(),
            self.l1_m.iter().map(|x| x * length_factor).collect(),
            Some(self.l1dot_mps.iter().map(|x| x * v).collect()),
            Some(self.l1ddot_mps2.iter().map(|x| x * a).collect()),
        )
    }

    /// The knot times [s].
    pub fn knot_times_s(&self) -> &[f64] {
        &self.t_s
    }
}

impl Profile for SampledProfile {
    fn duration_s(&self) -> f64 {
        self.t_s[self.t_s.len() - 1]
    }

    fn at(&self, t_s: f64) -> ProfilePoint {
        let t = t_s.clamp(0.0, self.duration_s());
        let i = self.pieces.interval(&self.t_s, t);
        self.pieces.at(i, self.t_s[i], t)
    }
}

/// First and second derivatives at the knots of the natural cubic spline
/// through `(x, y)` (second derivative zero at both ends), by the Thomas algorithm.
fn natural_spline_derivatives(x: &[f64], y: &[f64]) -> (Vec<f64>, Vec<f64>) {
    let n = x.len();
    let h: Vec<f64> = x.windows(2).map(|w| w[1] - w[0]).collect();
    let slope: Vec<f64> = (0..n - 1).map(|i| (y[i + 1] - y[i]) / h[i]).collect();
    // Second derivatives m[0] = m[n-1] = 0; interior rows
    // h[i-1] m[i-1] + 2 (h[i-1] + h[i]) m[i] + h[i] m[i+1] = 6 (slope[i] - slope[i-1]).
    let mut m = vec![0.0; n];
    if n > 2 {
        let mut diag = vec![0.0; n];
        let mut rhs = vec![0.0; n];
        for i in 1..n - 1 {
            diag[i] = 2.0 * (h[i - 1] + h[i]);
            rhs[i] = 6.0 * (slope[i] - slope[i - 1]);
        }
        for i in 2..n - 1 {
            let w = h[i - 1] / diag[i - 1];
            diag[i] -= w * h[i - 1];
            rhs[i] -= w * rhs[i - 1];
        }
        for i in (1..n - 1).rev() {
            m[i] = (rhs[i] - h[i] * m[i + 1]) / diag[i];
        }
    }
    let mut d1: Vec<f64> = (0..n - 1)
        .map(|i| slope[i] - h[i] * (2.0 * m[i] + m[i + 1]) / 6.0)
        .collect();
    d1.push(slope[n - 2] + h[n - 2] * (m[n - 2] + 2.0 * m[n - 1]) / 6.0);
    (d1, m)
}

/// Where a profile CSV's columns are.
struct Columns {
    t: usize,
    l1: usize,
    v: Option<usize>,
    a: Option<usize>,
}

impl Columns {
    /// `t_s` and `L1_m` are required; `L1ddot_mps2` needs `L1dot_mps`.
    fn of(header: &csv::StringRecord) -> Result<Self, String> {
        let column = |name: &str| header.iter().position(|h| h == name);
        let need = |name: &str| {
            column(name).ok_or_else(|| {
                format!(
                    "missing column `{name}` (header is `{}`)",
                    header.iter().collect::<Vec<_>>().join(",")
                )
            })
        };
        let (t, l1) = (need("t_s")?, need("L1_m")?);
        let (v, a) = (column("L1dot_mps"), column("L1ddot_mps2"));
        if a.is_some() && v.is_none() {
            return Err("column `L1ddot_mps2` needs `L1dot_mps` too".into());
        }
        Ok(Self { t, l1, v, a })
    }
}

/// Field `i` (column `name`) of `record` as a finite number.
fn number(record: &csv::StringRecord, i: usize, name: &str) -> Result<f64, String> {
    let text = record.get(i).unwrap_or("");
    let x: f64 = text
        .parse()
        .map_err(|_| format!("column `{name}`: `{text}` is not a number"))?;
    if x.is_finite() {
        Ok(x)
    } else {
        Err(format!("column `{name}`: {text} is not a finite number"))
    }
}

/// A knot after `prev` (the previous row's t): t starts at 0 and increases, L1 inside (0, L).
fn check_knot(prev: Option<f64>, ti: f64, li: f64, l_m: f64) -> Result<(), String> {
    match prev {
        None if ti.abs() > 1e-12 => {
            return Err(format!(
                "the first t_s must be 0 (the transit starts at t = 0), got {ti}"
            ));
        }
        Some(prev) if ti <= prev => return Err(format!("t_s = {ti} does not increase (previous row has {prev})")),
        _ => {}
    }
    if !(li > 0.0 && li < l_m) {
        return Err(format!("L1_m = {li} is outside (0, L) = (0, {l_m}) m"));
    }
    Ok(())
}

#[cfg(test)]
mod tests {
    use super::*;

    fn parse(text: &str) -> Result<SampledProfile, ProfileError> {
        SampledProfile::from_csv_reader(text.as_bytes(), "p.csv", 0.4)
    }

    fn line_and_reason(text: &str) -> (u64, String) {
        match parse(text) {
            Err(ProfileError::Malformed { line, reason, .. }) => (line, reason),
            other => panic!("expected a malformed-profile error, got {other:?}"),
        }
    }

    #[test]
    fn missing_column_is_named_on_the_header_line() {
        let (line, reason) = line_and_reason("t_s,L1dot_mps\n0,0\n1,0\n");
        assert_eq!(line, 1);
        assert!(reason.contains("L1_m"), "{reason}");
    }

    #[test]
    fn non_increasing_time_names_its_line() {
        let (line, reason) = line_and_reason("t_s,L1_m\n0,0.1\n1,0.2\n1,0.3\n");
        assert_eq!(line, 4);
        assert!(reason.contains("does not increase"), "{reason}");
    }

    #[test]
    fn nan_and_inf_are_rejected() {
        let (line, reason) = line_and_reason("t_s,L1_m\n0,0.1\n1,NaN\n");
        assert_eq!(line, 3);
        assert!(reason.contains("finite"), "{reason}");
        let (line, _) = line_and_reason("t_s,L1_m\n0,0.1\ninf,0.2\n");
        assert_eq!(line, 3);
    }

    #[test]
    fn l1_outside_the_tether_is_rejected() {
        let (line, reason) = line_and_reason("t_s,L1_m\n0,0.1\n1,0.4\n");
        assert_eq!(line, 3);
        assert!(reason.contains("outside (0, L)"), "{reason}");
        let (line, _) = line_and_reason("t_s,L1_m\n0,0.0\n1,0.2\n");
        assert_eq!(line, 2);
    }

    #[test]
    fn a_cubic_is_reproduced_exactly_from_its_derivatives() {
        // L1 = 0.04 + 0.32 (3 s^2 - 2 s^3), rest to rest over 4 s.
        let f = |t: f64| {
            let s = t / 4.0;
            (
                0.04 + 0.32 * (3.0 * s * s - 2.0 * s.powi(3)),
                0.32 * 6.0 * (s - s * s) / 4.0,
                0.32 * 6.0 * (1.0 - 2.0 * s) / 16.0,
            )
        };
        let t: Vec<f64> = (0..=8).map(|i| 0.5 * f64::from(i)).collect();
        let cols: Vec<_> = t.iter().map(|&t| f(t)).collect();
        let p = SampledProfile::from_knots(
            t.clone(),
            cols.iter().map(|c| c.0).collect(),
            Some(cols.iter().map(|c| c.1).collect()),
            Some(cols.iter().map(|c| c.2).collect()),
        );
        for k in 0..=400 {
            let tk = 0.01 * f64::from(k);
            let (l, v, a) = f(tk);
            let got = p.at(tk);
            assert!(
                (got.l1_m - l).abs() < 1e-14 && (got.l1dot_mps - v).abs() < 1e-13,
                "t = {tk}"
            );
            assert!(
                (got.l1ddot_mps2 - a).abs() < 1e-12,
                "t = {tk}: {} vs {a}",
                got.l1ddot_mps2
            );
        }
    }

    #[test]
    fn spline_from_positions_only_is_c2_and_interpolates() {
        let t: Vec<f64> = (0..=10).map(f64::from).collect();
        let l1: Vec<f64> = t.iter().map(|&t| 0.1 + 0.02 * t + 0.001 * (t * 0.7).sin()).collect();
        let p = SampledProfile::from_knots(t.clone(), l1.clone(), None, None);
        for (i, &tk) in t.iter().enumerate().skip(1).take(8) {
            assert!((p.at(tk).l1_m - l1[i]).abs() < 1e-15);
            let (lo, hi) = (p.at(tk - 1e-9), p.at(tk + 1e-9));
            assert!(
                (lo.l1ddot_mps2 - hi.l1ddot_mps2).abs() < 1e-7,
                "L1ddot jumps at knot {i}"
            );
        }
        assert!(p.at(0.0).l1ddot_mps2.abs() < 1e-15 && p.at(10.0).l1ddot_mps2.abs() < 1e-12);
    }
}
