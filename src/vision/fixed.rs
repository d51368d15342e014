//! A camera fixed above the turning table (calibration `camera.mounting =
//! "fixed"`, section `[fixed]`; model in `calibration/README.md`).
//!
//! World frame: origin where the vertical main shaft meets the table plane,
//! `Z` up, `X` the horizontal direction of the table's a1 (toward the reel)
//! at table angle ψ = 0, `Y` completing a right-handed frame. The table is
//! inclined by φ about its a2 axis (a1 points uphill) and turns about `Z` by
//! ψ, so a table point `(x, y)` [m] (physics.md frame B) is at
//! `Rz(ψ) (x cos φ, y, x sin φ)` in the world. The camera sees the world
//! through its pose (`rvec`, `tvec_m`: world to camera, OpenCV's convention)
//! and its intrinsics. The table-to-pixel map at ψ is then the homography
//! `K [R Rz(ψ) e1(φ) | R Rz(ψ) e2 | t]` of undistorted pixels.

use nalgebra::{Matrix3, Rotation3, Vector3};
use serde::{Deserialize, Serialize};

/// The fixed camera's pose and the table's geometry.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct FixedPose {
    /// World-to-camera rotation, a Rodrigues vector [rad] (OpenCV `rvec`).
    pub rvec: [f64; 3],
    /// World-to-camera translation [m]: the shaft point in camera coordinates.
    pub tvec_m: [f64; 3],
    /// Table inclination φ [deg].
    pub inclination_deg: f64,
    /// Table angle ψ at main-shaft position 0 [deg]: ψ = this + the shaft angle.
    #[serde(default)]
    pub psi0_deg: f64,
    /// A marker of another colour fixed on the table: it gives ψ when no
    /// telemetry does (replay of a recording that is not a run directory).
    pub fiducial: Option<Fiducial>,
}

/// A fiducial marker on the table.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct Fiducial {
    /// Its centre in table coordinates [m].
    pub table_m: [f64; 2],
    /// Its radius [m] (the simulated camera draws it this size).
    #[serde(default = "fiducial_radius")]
    pub radius_m: f64,
    /// HSV ranges `[[h, s, v] low, [h, s, v] high]` (OpenCV scale).
    #[serde(default = "fiducial_hsv")]
    pub hsv_ranges: Vec<[[u8; 3]; 2]>,
    /// Accepted blob area `[min, max]` [px].
    #[serde(default = "fiducial_area")]
    pub area_px: [f64; 2],
}

fn fiducial_radius() -> f64 {
    0.01
}

/// Green: far from the red markers in hue.
fn fiducial_hsv() -> Vec<[[u8; 3]; 2]> {
    vec![[[45, 120, 60], [80, 255, 255]]]
}

fn fiducial_area() -> [f64; 2] {
    [10.0, 20000.0]
}

/// Intrinsics as a matrix.
pub fn camera_matrix(fx: f64, fy: f64, cx: f64, cy: f64) -> Matrix3<f64> {
    Matrix3::new(fx, 0.0, cx, 0.0, fy, cy, 0.0, 0.0, 1.0)
}

impl FixedPose {
    /// The table inclination φ [rad].
    pub fn inclination_rad(&self) -> f64 {
        self.inclination_deg.to_radians()
    }

    /// Table ψ [rad] at main-shaft angle `shaft_rad`.
    pub fn psi_rad(&self, shaft_rad: f64) -> f64 {
        self.psi0_deg.to_radians() + shaft_rad
    }

    /// World position [m] of table point `p` at table angle `psi_rad`.
    pub fn world(&self, p: [f64; 2], psi_rad: f64) -> Vector3<f64> {
        let phi = self.inclination_rad();
        let local = Vector3::new(p[0] * phi.cos(), p[1], p[0] * phi.sin());
        Rotation3::from_axis_angle(&Vector3::z_axis(), psi_rad) * local
    }

    /// Table (metres) to undistorted pixel homography at `psi_rad`, for intrinsics `k`.
    pub fn table_to_pixel(&self, k: &Matrix3<f64>, psi_rad: f64) -> Matrix3<f64> {
        let r = Rotation3::new(Vector3::from(self.rvec));
        let rz = Rotation3::from_axis_angle(&Vector3::z_axis(), psi_rad);
        let phi = self.inclination_rad();
        let c1 = r * rz * Vector3::new(phi.cos(), 0.0, phi.sin());
        let c2 = r * rz * Vector3::y();
        let t = Vector3::from(self.tvec_m);
        k * Matrix3::from_columns(&[c1, c2, t])
    }

    /// ψ [rad] at which table point `fid_m` appears at undistorted pixel
    /// `(u, v)`, near `guess` if given: a scan over the circle the point
    /// sweeps, refined by golden-section search; with the pixel miss [px].
    pub fn psi_from_point(&self, k: &Matrix3<f64>, fid_m: [f64; 2], u: f64, v: f64, guess: Option<f64>) -> (f64, f64) {
        let miss = |psi: f64| {
            let q = self.table_to_pixel(k, psi) * Vector3::new(fid_m[0], fid_m[1], 1.0);
            (q[0] / q[2] - u).hypot(q[1] / q[2] - v)
        };
        let step = 0.5f64.to_radians();
        let (lo, n) = match guess {
            Some(g) => (g - 0.2, (0.4 / step) as usize),
            None => (-std::f64::consts::PI, (std::f64::consts::TAU / step) as usize),
        };
        let best = (0..=n)
            .map(|i| lo + i as f64 * step)
            .min_by(|&a, &b| miss(a).total_cmp(&miss(b)))
            .unwrap_or(0.0);
        let (mut a, mut b) = (best - step, best + step);
        let g = (5f64.sqrt() - 1.0) / 2.0;
        for _ in 0..60 {
            let (c, d) = (b - g * (b - a), a + g * (b - a));
            if miss(c) < miss(d) {
                b = d;
            } else {
                a = c;
            }
        }
        let psi = 0.5 * (a + b);
        (psi, miss(psi))
    }
}

/// The main shaft's angle over time, from telemetry: `(t_s, shaft_rad)`
/// samples in time order, linear between them. The live daemon and the
/// replay of a run directory read the same samples (telemetry.csv holds
/// them as the daemon had them), so they give the same angles.
#[derive(Debug, Clone, Default, PartialEq)]
pub struct ShaftAngles {
    samples: Vec<(f64, f64)>,
}

impl ShaftAngles {
    /// Adds a sample; one out of time order is ignored.
    pub fn push(&mut self, t_s: f64, shaft_rad: f64) {
        if self.samples.last().is_none_or(|&(t, _)| t_s > t) {
            self.samples.push((t_s, shaft_rad));
        }
    }

    /// The latest sample's time [s].
    pub fn last_s(&self) -> Option<f64> {
        self.samples.last().map(|s| s.0)
    }

    /// The angle at `t_s` [rad]: linear between the samples around it, or
    /// beyond the last by the last two samples' rate. `None` before the
    /// first sample or with fewer than two.
    pub fn at(&self, t_s: f64) -> Option<f64> {
        let s = &self.samples;
        if s.len() < 2 || t_s < s[0].0 {
            return None;
        }
        let k = s.partition_point(|p| p.0 <= t_s).clamp(1, s.len() - 1);
        let ((t0, a0), (t1, a1)) = (s[k - 1], s[k]);
        Some(a0 + (a1 - a0) * (t_s - t0) / (t1 - t0))
    }
}

/// A `telemetry.csv` that cannot give the shaft angles.
#[derive(Debug, thiserror::Error)]
#[error("{path}: {detail}")]
pub struct TelemetryError {
    /// The file.
    pub path: String,
    /// What was wrong, with the line.
    pub detail: String,
}

impl ShaftAngles {
    /// The shaft angles of a run's `telemetry.csv` (columns `t_s` and `shaft_rad`).
    pub fn from_telemetry_csv(path: &std::path::Path) -> Result<Self, TelemetryError> {
        let err = |detail: String| TelemetryError {
            path: path.display().to_string(),
            detail,
        };
        let mut r = csv::Reader::from_path(path).map_err(|e| err(e.to_string()))?;
        let headers = r.headers().map_err(|e| err(e.to_string()))?.clone();
        let col = |name: &str| {
            headers
                .iter()
                .position(|h| h == name)
                .ok_or_else(|| err(format!("no `{name}` column (expected a tetherlab run's telemetry.csv)")))
        };
        let (ct, ca) = (col("t_s")?, col("shaft_rad")?);
        let mut out = Self::default();
        for (n, rec) in r.records().enumerate() {
            let rec = rec.map_err(|e| err(e.to_string()))?;
            let field = |c: usize, name: &str| {
                rec.get(c)
                    .and_then(|v| v.parse::<f64>().ok())
                    .filter(|v| v.is_finite())
                    .ok_or_else(|| err(format!("line {}: `{name}`: expected a number", n + 2)))
            };
            out.push(field(ct, "t_s")?, field(ca, "shaft_rad")?);
        }
        Ok(out)
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn pose() -> FixedPose {
        FixedPose {
            // Looking down: camera z is world -Z, with a small tilt.
            rvec: [std::f64::consts::PI - 0.05, 0.03, 0.0],
            tvec_m: [0.02, -0.03, 2.4],
            inclination_deg: 12.0,
            psi0_deg: 0.0,
            fiducial: None,
        }
    }

    #[test]
    fn the_homography_matches_projecting_the_world_point() {
        let p = pose();
        let k = camera_matrix(1500.0, 1500.0, 640.0, 512.0);
        let r = Rotation3::new(Vector3::from(p.rvec));
        for (pt, psi) in [([0.7, 0.0], 0.0), ([0.5, -0.2], 1.0), ([0.3, 0.1], -2.5)] {
            let c = r * p.world(pt, psi) + Vector3::from(p.tvec_m);
            let direct = k * c;
            let h = p.table_to_pixel(&k, psi) * Vector3::new(pt[0], pt[1], 1.0);
            for i in 0..2 {
                assert!((direct[i] / direct[2] - h[i] / h[2]).abs() < 1e-9);
            }
        }
    }

    #[test]
    fn the_table_is_inclined_and_turns_about_the_vertical() {
        let p = pose();
        // The reel point climbs by R sin(phi) whatever psi; its height never changes.
        for psi in [0.0, 1.0, 3.0] {
            let w = p.world([0.7, 0.0], psi);
            assert!((w.z - 0.7 * 12f64.to_radians().sin()).abs() < 1e-12);
            assert!((w.x.hypot(w.y) - 0.7 * 12f64.to_radians().cos()).abs() < 1e-12);
            assert!((w.y.atan2(w.x) - psi).abs() < 1e-12);
        }
    }

    #[test]
    fn psi_is_recovered_from_one_point() {
        let p = pose();
        let k = camera_matrix(1500.0, 1500.0, 640.0, 512.0);
        let f = [0.74, 0.05];
        for psi in [-3.0, -0.4, 0.0, 1.3, 2.9] {
            let q = p.table_to_pixel(&k, psi) * Vector3::new(f[0], f[1], 1.0);
            let (got, miss) = p.psi_from_point(&k, f, q[0] / q[2], q[1] / q[2], None);
            let d = (got - psi + std::f64::consts::PI).rem_euclid(std::f64::consts::TAU) - std::f64::consts::PI;
            assert!(d.abs() < 1e-7 && miss < 1e-4, "psi {psi}: got {got}, miss {miss}");
            let (near, _) = p.psi_from_point(&k, f, q[0] / q[2], q[1] / q[2], Some(psi + 0.1));
            assert!((near - psi).abs() < 1e-7);
        }
    }

    #[test]
    fn shaft_angles_interpolate_and_extrapolate() {
        let mut s = ShaftAngles::default();
        assert_eq!(s.at(0.0), None);
        s.push(0.0, 0.0);
        s.push(0.02, 0.02);
        s.push(0.01, 5.0); // out of order: ignored
        s.push(0.04, 0.06);
        assert_eq!(s.at(-0.1), None);
        assert!((s.at(0.01).unwrap() - 0.01).abs() < 1e-15);
        assert!((s.at(0.03).unwrap() - 0.04).abs() < 1e-15);
        assert!((s.at(0.05).unwrap() - 0.08).abs() < 1e-15);
        assert_eq!(s.last_s(), Some(0.04));
    }
}
