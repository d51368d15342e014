//! Camera and table calibration files (schema: `calibration/README.md`).

use std::path::Path;

use nalgebra::Matrix3;
use serde::{Deserialize, Serialize};

pub use super::fixed::{camera_matrix, FixedPose};

/// A calibration file.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct Calibration {
    /// The camera.
    pub camera: Camera,
    /// Pixels to table coordinates.
    pub table: Table,
    /// Marker colours and sizes.
    #[serde(default)]
    pub markers: Markers,
    /// A fixed camera's pose (`mounting = "fixed"` only).
    pub fixed: Option<FixedPose>,
}

/// How the camera is mounted.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "kebab-case")]
pub enum Mounting {
    /// Rides with the table: table coordinates are fixed in the image.
    CoRotating,
    /// Fixed above the table: the map depends on each frame's table angle,
    /// from main-shaft telemetry or a fiducial (section `[fixed]`).
    Fixed,
}

/// Camera section.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct Camera {
    /// Mounting.
    pub mounting: Mounting,
    /// Image width [px].
    pub width_px: u32,
    /// Image height [px].
    pub height_px: u32,
    /// Focal length x [px] (optional intrinsics: all of fx, fy, cx, cy or none).
    pub fx: Option<f64>,
    /// Focal length y [px].
    pub fy: Option<f64>,
    /// Principal point x [px].
    pub cx: Option<f64>,
    /// Principal point y [px].
    pub cy: Option<f64>,
    /// OpenCV distortion `[k1, k2, p1, p2, k3]`.
    #[serde(default)]
    pub dist: [f64; 5],
}

/// Table section.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct Table {
    /// Homography: undistorted pixel `(u, v, 1)` to table `(x, y, 1)` [m],
    /// frame of physics.md (a co-rotating camera only: a fixed one's map
    /// changes with the table angle, see [`FixedPose`]).
    pub pixel_to_table: Option<[[f64; 3]; 3]>,
    /// Reel (mother) point in table coordinates [m].
    pub reel_m: [f64; 2],
}

/// Marker detection settings; the defaults work for red markers on dark curtains.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct Markers {
    /// HSV ranges `[[h, s, v] low, [h, s, v] high]` (OpenCV scale: H 0..180); red needs two.
    pub hsv_ranges: Vec<[[u8; 3]; 2]>,
    /// Accepted blob area `[min, max]` [px].
    pub area_px: [f64; 2],
}

impl Default for Markers {
    fn default() -> Self {
        Self {
            hsv_ranges: vec![[[0, 120, 60], [10, 255, 255]], [[170, 120, 60], [180, 255, 255]]],
            area_px: [30.0, 20000.0],
        }
    }
}

/// A calibration that cannot be used.
#[derive(Debug, thiserror::Error)]
pub enum CalibrationError {
    /// Unreadable file.
    #[error("cannot read calibration {path}: {source}")]
    Io {
        /// The file.
        path: String,
        /// Why.
        source: std::io::Error,
    },
    /// Bad TOML, missing or unknown key.
    #[error("calibration {path}: {message}")]
    Parse {
        /// The file.
        path: String,
        /// The parser's message (with the key and line).
        message: String,
    },
    /// A value out of range.
    #[error("calibration {path}: key `{key}`: {expected}")]
    Invalid {
        /// The file.
        path: String,
        /// The key, e.g. `camera.fx`.
        key: &'static str,
        /// What was expected.
        expected: String,
    },
}

impl Calibration {
    /// Reads and checks a calibration file.
    pub fn load(path: &Path) -> Result<Self, CalibrationError> {
        let name = path.display().to_string();
        let text = std::fs::read_to_string(path).map_err(|source| CalibrationError::Io {
            path: name.clone(),
            source,
        })?;
        Self::from_toml_str(&text, &name)
    }

    /// Parses and checks TOML; `origin` names it in errors.
    pub fn from_toml_str(text: &str, origin: &str) -> Result<Self, CalibrationError> {
        let cal: Self = toml::from_str(text).map_err(|e| CalibrationError::Parse {
            path: origin.into(),
            message: e.to_string(),
        })?;
        let bad = |key: &'static str, expected: String| {
            Err(CalibrationError::Invalid {
                path: origin.into(),
                key,
                expected,
            })
        };
        let c = &cal.camera;
        if c.width_px == 0 || c.height_px == 0 {
            return bad("camera.width_px", "image size must be > 0".into());
        }
        let intr = [c.fx, c.fy, c.cx, c.cy];
        if intr.iter().any(Option::is_some) && !intr.iter().all(|v| v.is_some_and(|v| v.is_finite() && v > 0.0)) {
            return bad("camera.fx", "give all of fx, fy, cx, cy (positive) or none".into());
        }
        if cal.camera.dist.iter().any(|d| *d != 0.0) && c.fx.is_none() {
            return bad(
                "camera.dist",
                "lens distortion needs the intrinsics fx, fy, cx, cy".into(),
            );
        }
        match (c.mounting, &cal.table.pixel_to_table, &cal.fixed) {
            (Mounting::CoRotating, Some(m), None) => {
                let h = Matrix3::from_fn(|i, j| m[i][j]);
                if !h.iter().all(|v| v.is_finite()) || h.determinant().abs() < 1e-30 {
                    return bad("table.pixel_to_table", "a finite, invertible 3x3 matrix".into());
                }
            }
            (Mounting::CoRotating, None, _) => {
                return bad("table.pixel_to_table", "the homography of a co-rotating camera".into())
            }
            (Mounting::CoRotating, Some(_), Some(_)) => {
                return bad("fixed", "no [fixed] section for mounting = \"co-rotating\"".into())
            }
            (Mounting::Fixed, Some(_), _) => {
                return bad(
                    "table.pixel_to_table",
                    "none for mounting = \"fixed\" (its map turns with the table: [fixed] gives it)".into(),
                )
            }
            (Mounting::Fixed, None, None) => {
                return bad(
                    "fixed",
                    "a [fixed] section (rvec, tvec_m, inclination_deg) for mounting = \"fixed\"; `tetherlab calibrate pose` writes it".into(),
                )
            }
            (Mounting::Fixed, None, Some(f)) => {
                if c.fx.is_none() {
                    return bad("camera.fx", "a fixed camera needs the intrinsics fx, fy, cx, cy".into());
                }
                if !f.rvec.iter().chain(&f.tvec_m).all(|v| v.is_finite()) || f.tvec_m[2] <= 0.0 {
                    return bad("fixed.tvec_m", "finite, with the shaft point in front of the camera (z > 0)".into());
                }
                if !(0.0..45.0).contains(&f.inclination_deg) {
                    return bad("fixed.inclination_deg", "the table's inclination, 0 to 45 degrees".into());
                }
                if let Some(fid) = &f.fiducial {
                    if fid.hsv_ranges.is_empty() || fid.radius_m.is_nan() || fid.radius_m <= 0.0 {
                        return bad("fixed.fiducial", "hsv_ranges (at least one) and radius_m > 0".into());
                    }
                }
            }
        }
        if cal.markers.hsv_ranges.is_empty() {
            return bad("markers.hsv_ranges", "at least one [[h, s, v], [h, s, v]] range".into());
        }
        if !(cal.markers.area_px[0] > 0.0 && cal.markers.area_px[1] > cal.markers.area_px[0]) {
            return bad("markers.area_px", "[min, max] with 0 < min < max".into());
        }
        Ok(cal)
    }

    /// The intrinsics matrix, if the file has one.
    pub fn camera_matrix(&self) -> Option<Matrix3<f64>> {
        let c = &self.camera;
        Some(camera_matrix(c.fx?, c.fy?, c.cx?, c.cy?))
    }

    /// Table (metres) to undistorted pixel homography, at table angle
    /// `psi_rad` for a fixed camera (`None` without one).
    pub fn table_to_pixel(&self, psi_rad: Option<f64>) -> Option<Matrix3<f64>> {
        match (&self.table.pixel_to_table, &self.fixed) {
            (Some(m), _) => Matrix3::from_fn(|i, j| m[i][j]).try_inverse(),
            (None, Some(f)) => Some(f.table_to_pixel(&self.camera_matrix()?, psi_rad?)),
            (None, None) => None,
        }
    }

    /// Undistorted pixel to table homography; see [`Calibration::table_to_pixel`].
    pub fn pixel_to_table_map(&self, psi_rad: Option<f64>) -> Option<Matrix3<f64>> {
        match &self.table.pixel_to_table {
            Some(m) => Some(Matrix3::from_fn(|i, j| m[i][j])),
            None => self.table_to_pixel(psi_rad)?.try_inverse(),
        }
    }

    /// Table coordinates [m] of an undistorted pixel (a co-rotating camera;
    /// NaN for a fixed one, whose map needs the table angle).
    pub fn pixel_to_table(&self, u_px: f64, v_px: f64) -> [f64; 2] {
        apply(self.pixel_to_table_map(None).as_ref(), u_px, v_px)
    }
}

/// `h` applied to `(u, v)`: NaN without a map.
pub fn apply(h: Option<&Matrix3<f64>>, u: f64, v: f64) -> [f64; 2] {
    let Some(h) = h else {
        return [f64::NAN; 2];
    };
    let q = h * nalgebra::Vector3::new(u, v, 1.0);
    [q[0] / q[2], q[1] / q[2]]
}

/// th1, th2 [rad] from the climber and subsatellite table positions (physics.md section 10).
pub fn angles(reel_m: [f64; 2], climber_m: [f64; 2], sub_m: [f64; 2]) -> (f64, f64) {
    let (x1, y1) = (climber_m[0], climber_m[1] - reel_m[1]);
    let (x2, y2) = (sub_m[0], sub_m[1] - reel_m[1]);
    (theta1(reel_m, climber_m), (y1 - y2).atan2(x1 - x2))
}

/// th1 alone [rad]: the reel-to-climber tether's angle needs no subsatellite.
pub fn theta1(reel_m: [f64; 2], climber_m: [f64; 2]) -> f64 {
    (reel_m[1] - climber_m[1]).atan2(reel_m[0] - climber_m[0])
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::dynamics::{Model, ModelParams};
    use nalgebra::Vector3;

    #[test]
    fn angles_invert_the_model_positions() {
        // physics.md section 1 positions, relative to the shaft: r_i = R a1 + d_i.
        let m = Model::new(&ModelParams::preset("rig-paper").expect("preset"));
        for (th1, th2, l1) in [(0.1, -0.2, 0.12), (-0.3, 0.25, 0.32), (0.0, 0.0, 0.2)] {
            let d = m.displacements(&Vector3::new(th1, th2, l1));
            let c = [m.r_m + d[0].x, d[0].y];
            let s = [m.r_m + d[1].x, d[1].y];
            let (a1, a2) = angles([m.r_m, 0.0], c, s);
            assert!(
                (a1 - th1).abs() < 1e-12 && (a2 - th2).abs() < 1e-12,
                "{a1} {a2} vs {th1} {th2}"
            );
        }
    }

    #[test]
    fn example_calibration_loads_and_errors_name_the_key() {
        let path = concat!(env!("CARGO_MANIFEST_DIR"), "/calibration/example.toml");
        let cal = Calibration::load(Path::new(path)).expect("example is valid");
        assert_eq!(cal.camera.mounting, Mounting::CoRotating);
        let text = std::fs::read_to_string(path).expect("read");
        let missing = text.replace("reel_m", "# reel_m");
        let err = Calibration::from_toml_str(&missing, "cal.toml").expect_err("missing key");
        assert!(
            err.to_string().contains("reel_m") && err.to_string().contains("cal.toml"),
            "{err}"
        );
        let partial = text.replace("fy = ", "# fy = ");
        let err = Calibration::from_toml_str(&partial, "cal.toml").expect_err("partial intrinsics");
        assert!(err.to_string().contains("camera.fx"), "{err}");
    }
}
