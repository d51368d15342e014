//! Calibration from a chessboard lying on the table: its corners found in
//! an image (OpenCV's `findChessboardCorners` with the fast check, refined
//! to sub-pixel), placed on the table where the operator laid the board,
//! and then either the co-rotating camera's homography (`calibrate table
//! --board`) or the fixed camera's pose from views at several table angles
//! (`calibrate pose`: OpenCV's SQPnP over every view's corners at once,
//! refined by Levenberg-Marquardt).

use std::path::Path;

use nalgebra::Vector3;
use opencv::calib3d;
use opencv::core::{self, Mat, Point3d, Vector};
use opencv::imgcodecs;
use opencv::prelude::*;

pub use super::board::find_board_in;
use super::calibrate::CalibrateError;
use super::calibration::Calibration;
use super::fixed::FixedPose;

/// Where the board lies on the table.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct BoardPlacement {
    /// Inner corners (columns, rows).
    pub corners: (i32, i32),
    /// Square size [m].
    pub square_m: f64,
    /// The first inner corner (OpenCV's corner 0) in table coordinates [m].
    pub origin_m: [f64; 2],
    /// Angle of the board's rows (corner 0 to corner 1) from a1 [rad],
    /// toward a2. The board lies face up, so its next row is a quarter turn
    /// clockwise from there, seen from above (toward -a2 when the rows run along a1).
    pub angle_rad: f64,
}

/// One view of the board for the fixed camera's pose.
#[derive(Debug, Clone, PartialEq)]
pub struct BoardView {
    /// The corners in the recorded (distorted) image [px], OpenCV's order.
    pub corners_px: Vec<[f64; 2]>,
    /// The main shaft's angle when the image was taken [rad].
    pub shaft_rad: f64,
}

/// A fitted pose.
#[derive(Debug, Clone, PartialEq)]
pub struct PoseFit {
    /// The pose (ψ0 = 0: table angle = shaft angle).
    pub pose: FixedPose,
    /// RMS reprojection error over every corner of every view [px].
    pub rms_px: f64,
    /// The worst corner's error [px].
    pub max_px: f64,
}

impl BoardPlacement {
    /// Table positions [m] of the inner corners, OpenCV's order (row by row).
    pub fn corners_m(&self) -> Vec<[f64; 2]> {
        let (c, s) = (self.angle_rad.cos(), self.angle_rad.sin());
        let (cols, rows) = self.corners;
        (0..rows)
            .flat_map(|r| (0..cols).map(move |k| (f64::from(k), f64::from(r))))
            .map(|(i, j)| {
                let (u, v) = (i * self.square_m, j * self.square_m);
                // A board face up, seen from above: the next row lies clockwise of the first.
                [self.origin_m[0] + c * u + s * v, self.origin_m[1] + s * u - c * v]
            })
            .collect()
    }
}

/// The board's inner corners in an image [px], or `None` if the board is
/// not in it (rejected quickly by the fast check).
pub fn find_board(image: &Path, corners: (i32, i32)) -> Result<Option<Vec<[f64; 2]>>, CalibrateError> {
    let name = image.display().to_string();
    let gray = imgcodecs::imread(&name, imgcodecs::IMREAD_GRAYSCALE)?;
    if gray.empty() {
        return Err(CalibrateError::Image(name));
    }
    Ok(find_board_in(&gray, corners)?.map(|v| v.iter().map(|p| [f64::from(p.x), f64::from(p.y)]).collect()))
}

/// Every view's corners: where they are in the world frame (the table at the
/// view's angle; the pose's own rvec and tvec are not used) and in the image.
fn correspondences(
    pose: &FixedPose,
    board: &BoardPlacement,
    views: &[BoardView],
) -> Result<(Vector<Point3d>, Vector<core::Point2d>), CalibrateError> {
    let on_table = board.corners_m();
    let mut world: Vector<Point3d> = Vector::new();
    let mut pixels: Vector<core::Point2d> = Vector::new();
    for v in views {
        if v.corners_px.len() != on_table.len() {
            return Err(CalibrateError::Data(format!(
                "a view has {} corners, the board {}",
                v.corners_px.len(),
                on_table.len()
            )));
        }
        for (p, px) in on_table.iter().zip(&v.corners_px) {
            let w = pose.world(*p, v.shaft_rad);
            world.push(Point3d::new(w.x, w.y, w.z));
            pixels.push(core::Point2d::new(px[0], px[1]));
        }
    }
    Ok((world, pixels))
}

/// Fits a fixed camera's pose to views of a board lying on the table at
/// several table angles, through the calibration's intrinsics; the table
/// is inclined by `inclination_deg`. The views must turn the table: one
/// angle alone leaves the shaft's axis unknown.
pub fn fit_pose(
    cal: &Calibration,
    board: &BoardPlacement,
    views: &[BoardView],
    inclination_deg: f64,
) -> Result<PoseFit, CalibrateError> {
    let (Some(fx), Some(fy), Some(cx), Some(cy)) = (cal.camera.fx, cal.camera.fy, cal.camera.cx, cal.camera.cy) else {
        return Err(CalibrateError::Data(
            "the calibration has no intrinsics: run `calibrate intrinsics` first".into(),
        ));
    };
    let spread = views.iter().map(|v| v.shaft_rad).fold(f64::NEG_INFINITY, f64::max)
        - views.iter().map(|v| v.shaft_rad).fold(f64::INFINITY, f64::min);
    if views.len() < 3 || spread < 20f64.to_radians() {
        return Err(CalibrateError::Data(format!(
            "{} view(s) spanning {:.0} degrees of table angle: at least 3, spanning 20 degrees or more, are needed",
            views.len(),
            spread.to_degrees()
        )));
    }
    let mut pose = FixedPose {
        rvec: [0.0; 3],
        tvec_m: [0.0; 3],
        inclination_deg,
        psi0_deg: 0.0,
        fiducial: cal.fixed.as_ref().and_then(|f| f.fiducial.clone()),
    };
    let (world, pixels) = correspondences(&pose, board, views)?;
    let k = Mat::from_slice_2d(&[[fx, 0.0, cx], [0.0, fy, cy], [0.0, 0.0, 1.0]])?;
    let d = Mat::from_slice(&cal.camera.dist)?.try_clone()?;
    let (mut rv, mut tv) = (Mat::default(), Mat::default());
    let ok = calib3d::solve_pnp(
        &world,
        &pixels,
        &k,
        &d,
        &mut rv,
        &mut tv,
        false,
        calib3d::SOLVEPNP_SQPNP,
    )?;
    if !ok {
        return Err(CalibrateError::Data(
            "OpenCV's SQPnP found no pose for these views".into(),
        ));
    }
    calib3d::solve_pnp_refine_lm_def(&world, &pixels, &k, &d, &mut rv, &mut tv)?;
    let mut projected: Vector<core::Point2d> = Vector::new();
    calib3d::project_points_def(&world, &rv, &tv, &k, &d, &mut projected)?;
    let errs: Vec<f64> = projected
        .iter()
        .zip(pixels.iter())
        .map(|(a, b)| (a.x - b.x).hypot(a.y - b.y))
        .collect();
    let rms_px = (errs.iter().map(|e| e * e).sum::<f64>() / errs.len() as f64).sqrt();
    let at = |m: &Mat, i: i32| m.at::<f64>(i).copied();
    pose.rvec = [at(&rv, 0)?, at(&rv, 1)?, at(&rv, 2)?];
    pose.tvec_m = [at(&tv, 0)?, at(&tv, 1)?, at(&tv, 2)?];
    if Vector3::from(pose.tvec_m).z <= 0.0 {
        return Err(CalibrateError::Data(
            "the fitted shaft point is behind the camera: check the board placement and the table angles".into(),
        ));
    }
    Ok(PoseFit {
        pose,
        rms_px,
        max_px: errs.iter().copied().fold(0.0, f64::max),
    })
}
