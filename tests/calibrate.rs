//! Camera and table calibration from synthetic data with a known camera.

use std::path::PathBuf;

use opencv::calib3d;
use opencv::core::{self, Mat, Point, Point2d, Point3d, Scalar, Size, Vector, CV_8UC1};
use opencv::imgcodecs;
use opencv::imgproc;
use opencv::prelude::*;
use tetherlab::vision::calibrate::{intrinsics, table_homography};
use tetherlab::vision::Calibration;

const K: [[f64; 3]; 3] = [[1400.0, 0.0, 645.0], [0.0, 1405.0, 508.0], [0.0, 0.0, 1.0]];
const DIST: [f64; 5] = [-0.12, 0.06, 0.0008, -0.0005, 0.0];

fn project(pts: &[[f64; 3]], rvec: [f64; 3], tvec: [f64; 3]) -> Vec<[f64; 2]> {
    let obj: Vector<Point3d> = pts.iter().map(|p| Point3d::new(p[0], p[1], p[2])).collect();
    let k = Mat::from_slice_2d(&K).expect("K");
    let d = Mat::from_slice(&DIST).expect("dist").try_clone().expect("own");
    let r = Mat::from_slice(&rvec).expect("r").try_clone().expect("own");
    let t = Mat::from_slice(&tvec).expect("t").try_clone().expect("own");
    let mut img: Vector<Point2d> = Vector::new();
    calib3d::project_points_def(&obj, &r, &t, &k, &d, &mut img).expect("project");
    img.iter().map(|p| [p.x, p.y]).collect()
}

/// A 10 x 7 squares board (9 x 6 inner corners, 25 mm) seen from pose (rvec, tvec), 4x supersampled.
fn board_image(rvec: [f64; 3], tvec: [f64; 3]) -> Mat {
    let ss = 4.0;
    let mut canvas = Mat::new_rows_cols_with_default(1024 * 4, 1280 * 4, CV_8UC1, Scalar::all(235.0)).expect("canvas");
    let q = 0.025;
    for i in -1..9 {
        for j in -1..6 {
            if (i + j) % 2 != 0 {
                continue;
            }
            let (x0, y0) = (f64::from(i) * q, f64::from(j) * q);
            let mut outline = Vec::new();
            for s in 0..32 {
                let f = f64::from(s % 8) / 8.0;
                let p = match s / 8 {
                    0 => [x0 + f * q, y0],
                    1 => [x0 + q, y0 + f * q],
                    2 => [x0 + q - f * q, y0 + q],
                    _ => [x0, y0 + q - f * q],
                };
                outline.push([p[0], p[1], 0.0]);
            }
            let px: Vector<Point> = project(&outline, rvec, tvec)
                .iter()
                .map(|p| Point::new((p[0] * ss * 16.0) as i32, (p[1] * ss * 16.0) as i32))
                .collect();
            let polys: Vector<Vector<Point>> = Vector::from_iter([px]);
            imgproc::fill_poly(
                &mut canvas,
                &polys,
                Scalar::all(25.0),
                imgproc::LINE_AA,
                4,
                Point::new(0, 0),
            )
            .expect("fill");
        }
    }
    let mut img = Mat::default();
    imgproc::resize(&canvas, &mut img, Size::new(1280, 1024), 0.0, 0.0, imgproc::INTER_AREA).expect("resize");
    img
}

#[test]
fn intrinsics_from_synthetic_chessboards_are_within_half_a_percent() {
    let dir = tempfile::tempdir().expect("tempdir");
    let poses = [
        ([0.15, -0.2, 0.02], [-0.11, -0.07, 0.55]),
        ([-0.25, 0.1, -0.05], [-0.12, -0.06, 0.6]),
        ([0.3, 0.25, 0.1], [-0.10, -0.09, 0.65]),
        ([-0.1, -0.35, 0.3], [-0.08, -0.05, 0.58]),
        ([0.4, 0.0, -0.2], [-0.13, -0.08, 0.7]),
        ([0.0, 0.4, 0.15], [-0.11, -0.07, 0.62]),
        ([-0.35, -0.15, -0.1], [-0.06, -0.04, 0.52]),
        ([0.2, 0.3, -0.3], [-0.15, -0.1, 0.75]),
    ];
    let mut paths: Vec<PathBuf> = Vec::new();
    for (k, (r, t)) in poses.iter().enumerate() {
        let p = dir.path().join(format!("board_{k}.png"));
        imgcodecs::imwrite_def(p.display().to_string(), &board_image(*r, *t)).expect("write");
        paths.push(p);
    }
    let blank = dir.path().join("blank.png");
    imgcodecs::imwrite_def(
        blank.display().to_string(),
        &Mat::new_rows_cols_with_default(1024, 1280, CV_8UC1, Scalar::all(128.0)).expect("blank"),
    )
    .expect("write");
    paths.push(blank.clone());
    let mut heard = Vec::new();
    let r = intrinsics(&paths, (9, 6), 0.025, &mut |k, _, found| heard.push((k, found))).expect("calibrates");
    assert_eq!(heard.len(), paths.len(), "progress for every image");
    assert_eq!(
        heard.last(),
        Some(&(poses.len(), false)),
        "the blank image, last, has no board"
    );
    assert!(r.warnings().is_empty(), "{:?}", r.warnings());
    assert_eq!(r.not_found, vec![blank], "the image without a board is named");
    assert_eq!(r.used.len(), poses.len());
    assert!((r.fx / K[0][0] - 1.0).abs() < 0.005, "fx {} vs {}", r.fx, K[0][0]);
    assert!((r.fy / K[1][1] - 1.0).abs() < 0.005, "fy {} vs {}", r.fy, K[1][1]);
    assert!(r.rms_px < 0.1, "reprojection RMS {} px", r.rms_px);
    eprintln!(
        "intrinsics: fx {:.2} ({:+.3} %), fy {:.2}, rms {:.4} px, k1 {:.4}",
        r.fx,
        100.0 * (r.fx / K[0][0] - 1.0),
        r.fy,
        r.rms_px,
        r.dist[0]
    );
}

#[test]
fn table_homography_residuals_are_below_half_a_millimetre() {
    let text = format!(
        "[camera]\nmounting = \"co-rotating\"\nwidth_px = 1280\nheight_px = 1024\nfx = {}\nfy = {}\ncx = {}\ncy = {}\ndist = {:?}\n[table]\npixel_to_table = [[1.0, 0.0, 0.0], [0.0, 1.0, 0.0], [0.0, 0.0, 1.0]]\nreel_m = [0.70, 0.0]\n",
        K[0][0], K[1][1], K[0][2], K[1][2], DIST
    );
    let cal = Calibration::from_toml_str(&text, "cal").expect("valid");
    // A tilted camera 0.9 m above the table; 20 marks on a grid with 0.1 px of pixel noise.
    let (rvec, tvec) = ([0.05, -0.08, 1.57], [0.01, -0.35, 0.9]);
    let marks: Vec<[f64; 3]> = (0..5)
        .flat_map(|i| (0..4).map(move |j| [0.25 + 0.1 * f64::from(i), -0.15 + 0.1 * f64::from(j), 0.0]))
        .collect();
    let px = project(&marks, rvec, tvec);
    let points: Vec<[f64; 4]> = marks
        .iter()
        .zip(&px)
        .enumerate()
        .map(|(k, (m, p))| {
            let n = 0.1 * ((k as f64 * 2.399).sin(), (k as f64 * 1.7).cos()).0;
            [p[0] + n, p[1] - n, m[0], m[1]]
        })
        .collect();
    assert!(
        points
            .iter()
            .all(|p| p[0] > 0.0 && p[0] < 1280.0 && p[1] > 0.0 && p[1] < 1024.0),
        "marks in view"
    );
    let (h, residuals) = table_homography(&cal, &points).expect("fits");
    let worst = residuals.iter().copied().fold(0.0, f64::max);
    assert!(worst < 0.5, "worst residual {worst} mm");
    let mut fitted = cal.clone();
    fitted.table.pixel_to_table = Some(h);
    assert!(
        core::determinant(&Mat::from_slice_2d(&h).expect("h"))
            .expect("det")
            .abs()
            > 0.0
    );
    eprintln!(
        "homography: worst residual {worst:.3} mm over {} points",
        residuals.len()
    );
    assert!(
        table_homography(&cal, &points[..3]).is_err(),
        "three points are not enough"
    );
}

/// `board` as a photo of it would be: a cluttered desk around the board
/// (dark and light boxes of many sizes, some touching: quads for the
/// corner finder to try), uneven light, lens blur and sensor noise.
fn photo_like(board: &Mat, seed: u64) -> Mat {
    let mut img = board.try_clone().expect("copy");
    let mut x = seed.wrapping_mul(0x9E37_79B9_7F4A_7C15) | 1;
    let mut next = |n: i32| {
        x ^= x << 13;
        x ^= x >> 7;
        x ^= x << 17;
        (x % n as u64) as i32
    };
    for _ in 0..400 {
        let (w, h) = (8 + next(60), 8 + next(60));
        let (u, v) = (next(1280 - w), next(1024 - h));
        // Leave the board itself (the middle of the image) as it is.
        if (200..1080).contains(&(u + w / 2)) && (150..870).contains(&(v + h / 2)) {
            continue;
        }
        let grey = if next(2) == 0 { 20 + next(40) } else { 200 + next(50) };
        imgproc::rectangle(
            &mut img,
            opencv::core::Rect::new(u, v, w, h),
            Scalar::all(f64::from(grey)),
            -1,
            imgproc::LINE_8,
            0,
        )
        .expect("box");
    }
    let mut light = Mat::default();
    let ramp: Vec<f32> = (0..1024 * 1280)
        .map(|i| 0.75 + 0.25 * (i % 1280) as f32 / 1280.0)
        .collect();
    let ramp2d = Mat::from_slice(&ramp)
        .expect("ramp")
        .reshape(1, 1024)
        .expect("rows")
        .try_clone()
        .expect("own");
    img.convert_to_def(&mut light, opencv::core::CV_32F).expect("f32");
    let mut lit = Mat::default();
    opencv::core::multiply_def(&light, &ramp2d, &mut lit).expect("light");
    let mut blurred = Mat::default();
    imgproc::gaussian_blur_def(&lit, &mut blurred, Size::new(0, 0), 1.2).expect("blur");
    let mut noise = Mat::new_rows_cols_with_default(1024, 1280, opencv::core::CV_32F, Scalar::all(0.0)).expect("noise");
    opencv::core::randn(&mut noise, &Scalar::all(0.0), &Scalar::all(5.0)).expect("randn");
    let mut noisy = Mat::default();
    opencv::core::add_def(&blurred, &noise, &mut noisy).expect("add");
    let mut out = Mat::default();
    noisy.convert_to_def(&mut out, CV_8UC1).expect("u8");
    out
}

/// Two cluttered 1280x1024 photos of the 10 x 7 squares board, asked for as
/// 10x7 inner corners (they are 9x6).
#[test]
fn a_wrong_board_size_is_reported_per_image_and_quickly() {
    let dir = tempfile::tempdir().expect("tempdir");
    for (k, (r, t)) in [
        ([0.15, -0.2, 0.02], [-0.11, -0.07, 0.55]),
        ([-0.25, 0.1, -0.05], [-0.12, -0.06, 0.6]),
    ]
    .iter()
    .enumerate()
    {
        let p = dir.path().join(format!("board_{k}.png"));
        let photo = photo_like(&board_image(*r, *t), k as u64 + 1);
        imgcodecs::imwrite_def(p.display().to_string(), &photo).expect("write");
    }
    let cal = dir.path().join("cal.toml");
    // The board has 9x6 inner corners; ask for 10x7.
    let started = std::time::Instant::now();
    let o = std::process::Command::new(env!("CARGO_BIN_EXE_tetherlab"))
        .args([
            "calibrate",
            "intrinsics",
            "--chessboard",
            "10x7",
            "--square-mm",
            "25",
            "--images",
        ])
        .arg(format!("{}/*.png", dir.path().display()))
        .arg("--calibration")
        .arg(&cal)
        .output()
        .expect("runs");
    let took_s = started.elapsed().as_secs_f64();
    let err = String::from_utf8_lossy(&o.stderr);
    assert!(!o.status.success(), "{err}");
    // Issue 23's bound, on cluttered 1280x1024 photos (before the search on a
    // shrunk image: 10 s per photo; with it about 0.3 s).
    assert!(took_s < 15.0, "a wrong board size took {took_s:.1} s to report");
    eprintln!("wrong board size on two 1280x1024 photos: reported in {took_s:.1} s");
    assert_eq!(err.matches("board not found").count(), 2, "one line per image: {err}");
    assert!(err.contains("image 1/2") && err.contains("image 2/2"), "{err}");
    assert!(err.contains("found in 0 image(s)"), "{err}");
    assert!(!cal.exists(), "nothing written");
    // And at its true size the board is found in both photos.
    for k in 0..2 {
        let p = dir.path().join(format!("board_{k}.png"));
        let found = tetherlab::vision::pose::find_board(&p, (9, 6)).expect("reads");
        assert_eq!(found.map(|c| c.len()), Some(54), "board_{k}.png at 9x6");
    }
}
