//! Finding a chessboard's inner corners in an image, in an order fixed on the
//! board itself: the intrinsics, the table homography and the pose fits all use it.

use opencv::calib3d;
use opencv::core::{self, Mat, Point2f, Size, TermCriteria, Vector};
use opencv::imgproc;
use opencv::prelude::*;

/// The longest side of the image the board is first looked for in [px]:
/// OpenCV's corner finder tries combinations of every dark quad it sees,
/// which on a cluttered 1280x1024 photo took 10 s per image for a board size
/// that is not there (and 2 s for one that is); at 640 px, 0.3 s and 0.05 s.
pub const SEARCH_SIDE_PX: i32 = 640;

/// [`super::pose::find_board`] on a grey image already read. The board is
/// found on the image shrunk to [`SEARCH_SIDE_PX`] (with OpenCV's fast
/// check, so a board size that is not there fails fast), then its corners
/// are refined to sub-pixel accuracy on the full image. A board too small to
/// be found shrunk is looked for by OpenCV's sector-based finder on the full
/// image (0.2 s on those photos, found or not). The corners come in a
/// fixed order on the board whatever way it faces the camera: corner 0 is
/// the one at a **black** corner square (a board with one odd and one even
/// count of inner corners has one black and one white square at the two
/// ends of a diagonal; OpenCV alone numbers from whichever end is top-left
/// in the image, which changes as the table turns).
pub fn find_board_in(gray: &Mat, corners: (i32, i32)) -> opencv::Result<Option<Vector<Point2f>>> {
    let Some(mut found_px) = coarse_corners(gray, corners)? else {
        return Ok(None);
    };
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

/// The board's inner corners on `gray` [px], found on the image shrunk to
/// [`SEARCH_SIDE_PX`] and scaled back (a pixel or so off: refined after).
fn coarse_corners(gray: &Mat, corners: (i32, i32)) -> opencv::Result<Option<Vector<Point2f>>> {
    let side = gray.cols().max(gray.rows());
    let scale = if side > SEARCH_SIDE_PX {
        f64::from(SEARCH_SIDE_PX) / f64::from(side)
    } else {
        1.0
    };
    let mut small = Mat::default();
    let search = if scale < 1.0 {
        imgproc::resize(gray, &mut small, Size::new(0, 0), scale, scale, imgproc::INTER_AREA)?;
        &small
    } else {
        gray
    };
    let mut found_px: Vector<Point2f> = Vector::new();
    let size = Size::new(corners.0, corners.1);
    let flags = calib3d::CALIB_CB_ADAPTIVE_THRESH | calib3d::CALIB_CB_NORMALIZE_IMAGE | calib3d::CALIB_CB_FAST_CHECK;
    if !calib3d::find_chessboard_corners(search, size, &mut found_px, flags)? {
        if scale == 1.0 {
            return Ok(None);
        }
        // A board too small to be found shrunk: the sector-based finder on the
        // full image (it fails as fast for a size that is not there).
        let found = calib3d::find_chessboard_corners_sb(gray, size, &mut found_px, calib3d::CALIB_CB_NORMALIZE_IMAGE)?;
        return Ok(found.then_some(found_px));
    }
    // Pixel centres: a shrunk image's pixel k covers the full one's [k/s, (k+1)/s).
    let up = |q: Point2f| {
        Point2f::new(
            ((f64::from(q.x) + 0.5) / scale - 0.5) as f32,
            ((f64::from(q.y) + 0.5) / scale - 0.5) as f32,
        )
    };
    Ok(Some(found_px.iter().map(up).collect()))
}
