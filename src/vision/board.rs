//! Finding a chessboard's inner corners in an image, in an order fixed on the
//! board itself: the intrinsics, the table homography and the pose fits all use it.

use opencv::calib3d;
use opencv::core::{self, Mat, Point2f, Size, TermCriteria, Vector};
use opencv::imgproc;
use opencv::prelude::*;

/// [`super::pose::find_board`] on a grey image already read. The corners come in a
/// fixed order on the board whatever way it faces the camera: corner 0 is
/// the one at a **black** corner square (a board with one odd and one even
/// count of inner corners has one black and one white square at the two
/// ends of a diagonal; OpenCV alone numbers from whichever end is top-left
/// in the image, which changes as the table turns).
pub fn find_board_in(gray: &Mat, corners: (i32, i32)) -> opencv::Result<Option<Vector<Point2f>>> {
    let mut found_px: Vector<Point2f> = Vector::new();
    let found = calib3d::find_chessboard_corners(
        gray,
        Size::new(corners.0, corners.1),
        &mut found_px,
        calib3d::CALIB_CB_ADAPTIVE_THRESH | calib3d::CALIB_CB_NORMALIZE_IMAGE | calib3d::CALIB_CB_FAST_CHECK,
    )?;
    if !found {
        return Ok(None);
    }
    let crit = TermCriteria::new(core::TermCriteria_COUNT + core::TermCriteria_EPS, 100, 1e-4)?;
    imgproc::corner_sub_pix(gray, &mut found_px, Size::new(5, 5), Size::new(-1, -1), crit)?;
    // Grey level half a square outward diagonally from corner 0 (the corner
    // square), and half a square out along the rows only (its neighbour).
    let p = |i: usize| found_px.get(i).map(|q| (f64::from(q.x), f64::from(q.y)));
    let (c0, c1, cr) = (p(0)?, p(1)?, p(corners.0 as usize)?);
    let grey = |x: f64, y: f64| -> opencv::Result<f64> {
        let (xi, yi) = (x.round() as i32, y.round() as i32);
        if xi < 0 || yi < 0 || xi >= gray.cols() || yi >= gray.rows() {
            return Ok(f64::NAN);
        }
        Ok(f64::from(*gray.at_2d::<u8>(yi, xi)?))
    };
    let corner_square = grey(
        c0.0 + 0.5 * ((c0.0 - c1.0) + (c0.0 - cr.0)),
        c0.1 + 0.5 * ((c0.1 - c1.1) + (c0.1 - cr.1)),
    )?;
    let neighbour = grey(
        c0.0 + 0.5 * ((c0.0 - c1.0) + (cr.0 - c0.0)),
        c0.1 + 0.5 * ((c0.1 - c1.1) + (cr.1 - c0.1)),
    )?;
    if corner_square > neighbour {
        let mut v: Vec<Point2f> = found_px.to_vec();
        v.reverse();
        found_px = Vector::from_iter(v);
    }
    Ok(Some(found_px))
}
