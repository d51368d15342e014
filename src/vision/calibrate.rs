//! Calibration from data: camera intrinsics from chessboard images
//! (OpenCV calibrateCamera), the table homography from point
//! correspondences (findHomography after undistortion), and marker colours.

use std::path::{Path, PathBuf};

use opencv::calib3d;
use opencv::core::{self, Mat, Point2f, Point3f, Size, TermCriteria, Vector};
use opencv::imgcodecs;
use opencv::imgproc;
use opencv::prelude::*;

use super::board::find_board_in;
use super::track::Tracker;
use super::{Calibration, Mounting};

/// Result of an intrinsics calibration.
#[derive(Debug, Clone, PartialEq)]
pub struct Intrinsics {
    /// Focal lengths and principal point [px].
    pub fx: f64,
    /// fy [px].
    pub fy: f64,
    /// cx [px].
    pub cx: f64,
    /// cy [px].
    pub cy: f64,
    /// `[k1, k2, p1, p2, k3]`.
    pub dist: [f64; 5],
    /// RMS reprojection error [px].
    pub rms_px: f64,
    /// Image size [px].
    pub size: (u32, u32),
    /// Images whose board was found.
    pub used: Vec<PathBuf>,
    /// Images whose board was not found (named, never silently skipped).
    pub not_found: Vec<PathBuf>,
}

/// Calibration from data failed.
#[derive(Debug, thiserror::Error)]
pub enum CalibrateError {
    /// Too little usable data.
    #[error("{0}")]
    Data(String),
    /// An image could not be read.
    #[error("cannot read image {0}")]
    Image(String),
    /// OpenCV failed.
    #[error("OpenCV: {0}")]
    OpenCv(#[from] opencv::Error),
}

impl Intrinsics {
    /// What looks wrong with the fit, in words (empty if nothing does): a
    /// distortion coefficient far outside what lenses have, or a large
    /// reprojection error, usually means too few or too similar views.
    pub fn warnings(&self) -> Vec<String> {
        let mut out = Vec::new();
        for (name, k, limit) in [
            ("k1", self.dist[0], 1.0),
            ("k2", self.dist[1], 5.0),
            ("k3", self.dist[4], 5.0),
        ] {
            if k.abs() > limit {
                out.push(format!(
                    "{name} = {k:.3} (|{name}| > {limit}): a fit this strong usually means too few or too similar views; \
                     add boards near the image corners and at other tilts, and check an undistorted image"
                ));
            }
        }
        if self.rms_px > 1.0 {
            out.push(format!(
                "reprojection RMS {:.3} px (> 1 px): the corners do not fit one camera; check focus, motion blur and the board size",
                self.rms_px
            ));
        }
        out
    }
}

/// Calibrates intrinsics from chessboard images with `board` inner corners
/// (columns, rows) of `square_m` metres. `progress` hears each image as it
/// is done: its number, path and whether the board was found. A board that
/// is not in an image is rejected quickly (OpenCV's fast check), not searched
/// for at length.
pub fn intrinsics(
    images: &[PathBuf],
    board: (i32, i32),
    square_m: f64,
    progress: &mut dyn FnMut(usize, &Path, bool),
) -> Result<Intrinsics, CalibrateError> {
    let mut object: Vector<Vector<Point3f>> = Vector::new();
    let mut image_pts: Vector<Vector<Point2f>> = Vector::new();
    let (mut used, mut not_found) = (Vec::new(), Vec::new());
    let mut size: Option<Size> = None;
    let grid: Vector<Point3f> = (0..board.1)
        .flat_map(|r| {
            (0..board.0)
                .map(move |c| Point3f::new((f64::from(c) * square_m) as f32, (f64::from(r) * square_m) as f32, 0.0))
        })
        .collect();
    for (k, path) in images.iter().enumerate() {
        let name = path.display().to_string();
        let gray = imgcodecs::imread(&name, imgcodecs::IMREAD_GRAYSCALE)?;
        if gray.empty() {
            return Err(CalibrateError::Image(name));
        }
        let s = gray.size()?;
        if size.is_some_and(|z| z != s) {
            return Err(CalibrateError::Data(format!(
                "{name} is {}x{} px, the others {:?}",
                s.width, s.height, size
            )));
        }
        size = Some(s);
        // The board's own corner order (corner 0 at its black corner square) is
        // as good as OpenCV's for the intrinsics: each view has its own pose.
        let corners = find_board_in(&gray, board)?;
        progress(k, path, corners.is_some());
        let Some(corners) = corners else {
            not_found.push(path.clone());
            continue;
        };
        object.push(grid.clone());
        image_pts.push(corners);
        used.push(path.clone());
    }
    let Some(size) = size else {
        return Err(CalibrateError::Data("no images given".into()));
    };
    if used.len() < 3 {
        return Err(CalibrateError::Data(format!(
            "the board was found in {} image(s); at least 3 are needed",
            used.len()
        )));
    }
    let mut k = Mat::default();
    let mut d = Mat::default();
    let (mut rv, mut tv) = (Vector::<Mat>::new(), Vector::<Mat>::new());
    let crit = TermCriteria::new(core::TermCriteria_COUNT + core::TermCriteria_EPS, 100, 1e-12)?;
    let rms = calib3d::calibrate_camera(&object, &image_pts, size, &mut k, &mut d, &mut rv, &mut tv, 0, crit)?;
    let at = |m: &Mat, i: i32, j: i32| m.at_2d::<f64>(i, j).copied();
    let dist: Vec<f64> = (0..5).map(|i| d.at::<f64>(i).copied()).collect::<opencv::Result<_>>()?;
    Ok(Intrinsics {
        fx: at(&k, 0, 0)?,
        fy: at(&k, 1, 1)?,
        cx: at(&k, 0, 2)?,
        cy: at(&k, 1, 2)?,
        dist: [dist[0], dist[1], dist[2], dist[3], dist[4]],
        rms_px: rms,
        size: (size.width as u32, size.height as u32),
        used,
        not_found,
    })
}

/// Fits the pixel-to-table homography to `(u_px, v_px, x_m, y_m)` points
/// (after undistortion with the calibration's intrinsics, if any). Returns
/// the matrix and each point's residual [mm].
pub fn table_homography(cal: &Calibration, points: &[[f64; 4]]) -> Result<([[f64; 3]; 3], Vec<f64>), CalibrateError> {
    if points.len() < 4 {
        return Err(CalibrateError::Data(format!(
            "{} correspondences given; at least 4 are needed",
            points.len()
        )));
    }
    if cal.camera.mounting == Mounting::Fixed {
        return Err(CalibrateError::Data(
            "a fixed camera has no single table homography (it turns with the table): use `calibrate pose`".into(),
        ));
    }
    let mut identity = cal.clone();
    identity.table.pixel_to_table = Some([[1.0, 0.0, 0.0], [0.0, 1.0, 0.0], [0.0, 0.0, 1.0]]);
    let undistort = Tracker::new(&identity, None)?;
    let mut src: Vector<Point2f> = Vector::new();
    let mut dst: Vector<Point2f> = Vector::new();
    for p in points {
        let u = undistort.to_table(p[0], p[1])?;
        src.push(Point2f::new(u[0] as f32, u[1] as f32));
        dst.push(Point2f::new(p[2] as f32, p[3] as f32));
    }
    let h = calib3d::find_homography(&src, &dst, &mut core::no_array(), 0, 3.0)?;
    if h.empty() {
        return Err(CalibrateError::Data(
            "the correspondences do not determine a homography (collinear points?)".into(),
        ));
    }
    let mut m = [[0.0; 3]; 3];
    for (i, row) in m.iter_mut().enumerate() {
        for (j, v) in row.iter_mut().enumerate() {
            *v = *h.at_2d::<f64>(i as i32, j as i32)?;
        }
    }
    let mut fitted = cal.clone();
    fitted.table.pixel_to_table = Some(m);
    let residuals = points
        .iter()
        .zip(src.iter())
        .map(|(p, s)| {
            let q = fitted.pixel_to_table(f64::from(s.x), f64::from(s.y));
            1e3 * (q[0] - p[2]).hypot(q[1] - p[3])
        })
        .collect();
    Ok((m, residuals))
}

/// Image files matching a glob pattern, sorted.
pub fn expand_images(pattern: &str) -> Result<Vec<PathBuf>, CalibrateError> {
    let paths = glob::glob(pattern).map_err(|e| CalibrateError::Data(format!("bad pattern {pattern}: {e}")))?;
    let mut out: Vec<PathBuf> = paths.filter_map(Result::ok).collect();
    out.sort();
    if out.is_empty() {
        return Err(CalibrateError::Data(format!("no image matches {pattern}")));
    }
    Ok(out)
}

/// HSV ranges suggested from a frame's red markers, and what they came from.
#[derive(Debug, Clone, PartialEq)]
pub struct ColorSuggestion {
    /// `[[h, s, v] low, [h, s, v] high]` per band (red wraps around hue 0).
    pub ranges: Vec<[[u8; 3]; 2]>,
    /// The frame's size [px].
    pub size: (u32, u32),
    /// The red blobs the ranges were taken from: centroid `(u, v)` [px] and area [px].
    pub blobs: Vec<(f64, f64, u32)>,
}

/// Suggests HSV ranges from the red markers of `frame`: every saturated red
/// pixel counts, and the blobs they form are reported so the operator can
/// see that they are the markers (and not a reflection).
pub fn suggest_colors(frame: &Path) -> Result<ColorSuggestion, CalibrateError> {
    let name = frame.display().to_string();
    let bgr = imgcodecs::imread(&name, imgcodecs::IMREAD_COLOR)?;
    if bgr.empty() {
        return Err(CalibrateError::Image(name));
    }
    let mut hsv = Mat::default();
    imgproc::cvt_color_def(&bgr, &mut hsv, imgproc::COLOR_BGR2HSV)?;
    let mut mask = Mat::new_rows_cols_with_default(hsv.rows(), hsv.cols(), core::CV_8UC1, core::Scalar::all(0.0))?;
    let (mut s, mut v, mut low_hue, mut high_hue) = (Vec::new(), Vec::new(), 0u8, 180u8);
    for y in 0..hsv.rows() {
        for x in 0..hsv.cols() {
            let p = *hsv.at_2d::<core::Vec3b>(y, x)?;
            let red = p[0] <= 15 || p[0] >= 165;
            if red && p[1] >= 80 && p[2] >= 50 {
                *mask.at_2d_mut::<u8>(y, x)? = 255;
                s.push(p[1]);
                v.push(p[2]);
                if p[0] <= 15 {
                    low_hue = low_hue.max(p[0]);
                } else {
                    high_hue = high_hue.min(p[0]);
                }
            }
        }
    }
    if s.len() < 20 {
        return Err(CalibrateError::Data(format!(
            "{name}: no red marker found (fewer than 20 red pixels)"
        )));
    }
    let (mut labels, mut stats, mut centroids) = (Mat::default(), Mat::default(), Mat::default());
    let n = imgproc::connected_components_with_stats_def(&mask, &mut labels, &mut stats, &mut centroids)?;
    let mut blobs = Vec::new();
    for l in 1..n {
        let area = *stats.at_2d::<i32>(l, imgproc::CC_STAT_AREA)?;
        if area >= 20 {
            blobs.push((
                *centroids.at_2d::<f64>(l, 0)?,
                *centroids.at_2d::<f64>(l, 1)?,
                area as u32,
            ));
        }
    }
    blobs.sort_by_key(|b| std::cmp::Reverse(b.2));
    s.sort_unstable();
    v.sort_unstable();
    let pct = |x: &[u8], p: f64| crate::quantile::quantile(x, p).unwrap_or(0);
    let (s_lo, v_lo) = (pct(&s, 0.02).saturating_sub(20), pct(&v, 0.02).saturating_sub(20));
    Ok(ColorSuggestion {
        ranges: vec![
            [[0, s_lo, v_lo], [low_hue.saturating_add(3).min(20), 255, 255]],
            [[high_hue.saturating_sub(3).max(160), s_lo, v_lo], [180, 255, 255]],
        ],
        size: (bgr.cols() as u32, bgr.rows() as u32),
        blobs,
    })
}
