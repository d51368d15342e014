//! Issue 13 sections 1 and 3: calibration from a chessboard lying on the
//! table, found automatically. Board images are rendered through a known
//! camera (OpenCV's warpPerspective of a board texture through the table's
//! homography), then:
//! - `calibrate pose` recovers a fixed camera's pose from views at six
//!   table angles;
//! - `calibrate table --board` recovers a co-rotating camera's homography;
//! - `calibrate grab` captures frames from a camera (a video file played as
//!   one) and says in which the board is.

mod common;

use std::path::{Path, PathBuf};

use nalgebra::{Matrix3, Vector3};
use opencv::core::{Mat, Scalar, Size, CV_8UC1};
use opencv::prelude::*;
use opencv::{imgcodecs, imgproc, videoio};
use tetherlab::vision::Calibration;

/// 9x6 inner corners of 30 mm, corner 0 at (0.42, -0.09) on the table, rows along a1.
const BOARD: (i32, i32) = (9, 6);
const SQUARE_M: f64 = 0.03;
const ORIGIN_M: [f64; 2] = [0.42, -0.09];
/// Texture pixels per square.
const Q: f64 = 40.0;

/// The board's texture: one white square of border, the checker with a black corner square at corner 0.
fn texture() -> Mat {
    let (w, h) = ((BOARD.0 + 3) * Q as i32, (BOARD.1 + 3) * Q as i32);
    let mut m = Mat::new_rows_cols_with_default(h, w, CV_8UC1, Scalar::all(235.0)).expect("mat");
    for j in 0..=BOARD.1 {
        for i in 0..=BOARD.0 {
            if (i + j) % 2 == 0 {
                let r = opencv::core::Rect::new((i + 1) * Q as i32, (j + 1) * Q as i32, Q as i32, Q as i32);
                imgproc::rectangle(&mut m, r, Scalar::all(25.0), -1, imgproc::LINE_8, 0).expect("square");
            }
        }
    }
    m
}

/// Texture pixel to table [m] (homogeneous): the board lies face up, its
/// texture's right along a1 and its texture's down along -a2 (seen from above).
fn texture_to_table() -> Matrix3<f64> {
    // Pixel centres are at integers: the squares' edges, between pixels, at 2Q - 0.5.
    let (k, c) = (SQUARE_M / Q, 2.0 * Q - 0.5);
    Matrix3::new(k, 0.0, ORIGIN_M[0] - c * k, 0.0, -k, ORIGIN_M[1] + c * k, 0.0, 0.0, 1.0)
}

/// The board seen through `table_to_pixel` (no lens distortion), as a grey image.
fn render(table_to_pixel: &Matrix3<f64>, size: (i32, i32), path: &Path) {
    let h = table_to_pixel * texture_to_table();
    let hm = Mat::from_slice_2d(&[
        [h[(0, 0)], h[(0, 1)], h[(0, 2)]],
        [h[(1, 0)], h[(1, 1)], h[(1, 2)]],
        [h[(2, 0)], h[(2, 1)], h[(2, 2)]],
    ])
    .expect("h");
    let mut out = Mat::default();
    imgproc::warp_perspective(
        &texture(),
        &mut out,
        &hm,
        Size::new(size.0, size.1),
        imgproc::INTER_LINEAR,
        opencv::core::BORDER_CONSTANT,
        Scalar::all(20.0),
    )
    .expect("warp");
    imgcodecs::imwrite_def(path.to_str().expect("utf-8"), &out).expect("write");
}

fn fixed_calibration(dir: &Path) -> (PathBuf, Calibration) {
    let text =
        std::fs::read_to_string(Path::new(env!("CARGO_MANIFEST_DIR")).join("calibration/paper-camera-fixed.toml"))
            .expect("file")
            .replace("dist = [-0.02, 0.0, 0.0, 0.0, 0.0]", "dist = [0.0, 0.0, 0.0, 0.0, 0.0]");
    let p = dir.join("fixed.toml");
    std::fs::write(&p, &text).expect("write");
    (p.clone(), Calibration::load(&p).expect("valid"))
}

fn board_args() -> Vec<String> {
    [
        "--chessboard",
        "9x6",
        "--square-mm",
        "30",
        "--board-at",
        &format!("{},{}", ORIGIN_M[0], ORIGIN_M[1]),
    ]
    .iter()
    .map(|s| s.to_string())
    .collect()
}

fn run(args: &[String]) -> String {
    let a: Vec<&str> = args.iter().map(String::as_str).collect();
    let o = common::tetherlab(&a);
    let out = String::from_utf8_lossy(&o.stdout).to_string();
    assert!(o.status.success(), "{out}\n{}", String::from_utf8_lossy(&o.stderr));
    out
}

#[test]
fn calibrate_pose_recovers_a_fixed_cameras_pose_from_a_board_at_six_table_angles() {
    let tmp = tempfile::tempdir().expect("tmp");
    let (path, truth) = fixed_calibration(tmp.path());
    let size = (truth.camera.width_px as i32, truth.camera.height_px as i32);
    let shaft_deg = [0.0, 60.0, 120.0, 180.0, 240.0, 300.0];
    for (k, deg) in shaft_deg.iter().enumerate() {
        let h = truth.table_to_pixel(Some(f64::to_radians(*deg))).expect("map");
        render(&h, size, &tmp.path().join(format!("board_{k}.png")));
    }
    // Start from a file that knows only the camera: its pose is what is fitted.
    let text = std::fs::read_to_string(&path).expect("read");
    let blank = text
        .replace("rvec = [3.11, 0.03, 0.0]", "rvec = [3.0, 0.0, 0.0]")
        .replace("tvec_m = [0.01, -0.02, 2.5]", "tvec_m = [0.0, 0.0, 1.0]");
    assert_ne!(blank, text);
    std::fs::write(&path, blank).expect("write");
    let mut args: Vec<String> = ["calibrate", "pose", "--images"]
        .iter()
        .map(|s| s.to_string())
        .collect();
    args.push(tmp.path().join("board_*.png").display().to_string());
    args.extend(["--shaft-deg".into(), "0,60,120,180,240,300".into()]);
    args.extend(board_args());
    args.extend(["--calibration".into(), path.display().to_string()]);
    let out = run(&args);
    assert!(out.contains("pose from 6 views"), "{out}");
    let fitted = Calibration::load(&path).expect("the written file loads");
    // The same pixels for table points all over the table, at any table angle.
    let mut worst_px = 0.0f64;
    for psi in [0.3, 1.7, 4.0] {
        let (a, b) = (
            truth.table_to_pixel(Some(psi)).expect("map"),
            fitted.table_to_pixel(Some(psi)).expect("map"),
        );
        for p in [[0.70, 0.0], [0.35, 0.05], [0.55, -0.04], [0.30, -0.06]] {
            let (u, v) = (a * Vector3::new(p[0], p[1], 1.0), b * Vector3::new(p[0], p[1], 1.0));
            worst_px = worst_px.max((u[0] / u[2] - v[0] / v[2]).hypot(u[1] / u[2] - v[1] / v[2]));
        }
    }
    assert!(
        worst_px < 0.3,
        "the fitted pose maps table points {worst_px:.3} px away"
    );
    let (t, f) = (truth.fixed.expect("pose"), fitted.fixed.expect("pose"));
    let dt = (Vector3::from(t.tvec_m) - Vector3::from(f.tvec_m)).norm();
    assert!(dt < 2e-3, "shaft point {dt} m off");
    assert!(f.fiducial.is_some(), "the fiducial was kept");
    eprintln!(
        "calibrate pose: table points within {worst_px:.3} px at any table angle; shaft point within {:.2} mm",
        dt * 1e3
    );

    // One table angle cannot give the shaft's axis: refused, saying why.
    let mut one = args.clone();
    let i = one.iter().position(|a| a == "--images").expect("images") + 1;
    one[i] = tmp.path().join("board_0.png").display().to_string();
    let j = one.iter().position(|a| a == "--shaft-deg").expect("angles") + 1;
    one[j] = "0".into();
    let o = common::tetherlab(&one.iter().map(String::as_str).collect::<Vec<_>>());
    let err = String::from_utf8_lossy(&o.stderr);
    assert!(!o.status.success() && err.contains("at least 3"), "{err}");
}

#[test]
fn calibrate_table_finds_the_board_and_grab_captures_frames() {
    let tmp = tempfile::tempdir().expect("tmp");
    let example = Path::new(env!("CARGO_MANIFEST_DIR")).join("calibration/example.toml");
    let text = std::fs::read_to_string(&example).expect("example");
    let truth = Calibration::from_toml_str(&text, "example.toml").expect("valid");
    assert_eq!(truth.camera.dist[0], -0.05);
    let size = (truth.camera.width_px as i32, truth.camera.height_px as i32);
    // Lens distortion off: warpPerspective draws through the homography alone.
    let no_lens = text.replace(
        "dist = [-0.05, 0.01, 0.0, 0.0, 0.0]",
        "dist = [0.0, 0.0, 0.0, 0.0, 0.0]",
    );
    assert_ne!(no_lens, text);
    let cal: Calibration = Calibration::from_toml_str(&no_lens, "x").expect("valid");
    let h = cal.table_to_pixel(None).expect("map");
    let image = tmp.path().join("board.png");
    render(&h, size, &image);

    // grab: a video of the board played as a camera.
    let video = tmp.path().join("cam.avi");
    let mut w = videoio::VideoWriter::new(
        video.to_str().expect("utf-8"),
        videoio::VideoWriter::fourcc('M', 'J', 'P', 'G').expect("fourcc"),
        10.0,
        Size::new(size.0, size.1),
        true,
    )
    .expect("writer");
    let grey = imgcodecs::imread(image.to_str().expect("utf-8"), imgcodecs::IMREAD_COLOR).expect("read");
    for _ in 0..3 {
        w.write(&grey).expect("frame");
    }
    w.release().expect("close");
    let grabbed = tmp.path().join("grabbed");
    let out = run(&[
        "calibrate".into(),
        "grab".into(),
        "--device".into(),
        video.display().to_string(),
        "--count".into(),
        "2".into(),
        "--chessboard".into(),
        "9x6".into(),
        "--out".into(),
        grabbed.display().to_string(),
    ]);
    assert_eq!(out.matches("board found").count(), 2, "{out}");
    assert!(grabbed.join("grab_001.png").exists());

    // table --board on a grabbed frame: the homography of the example camera.
    let file = tmp.path().join("cal.toml");
    std::fs::write(&file, no_lens.replace("pixel_to_table", "#pixel_to_table")).expect("write");
    let mut args: Vec<String> = ["calibrate", "table", "--board"]
        .iter()
        .map(|s| s.to_string())
        .collect();
    args.push(grabbed.join("grab_000.png").display().to_string());
    args.extend(board_args());
    args.extend(["--calibration".into(), file.display().to_string()]);
    let out = run(&args);
    assert!(out.contains("chessboard 9x6 found"), "{out}");
    let fitted = Calibration::load(&file).expect("loads");
    let mut worst_m = 0.0f64;
    for p in [[200.0, 150.0], [640.0, 512.0], [1000.0, 800.0]] {
        let (a, b) = (cal.pixel_to_table(p[0], p[1]), fitted.pixel_to_table(p[0], p[1]));
        worst_m = worst_m.max((a[0] - b[0]).hypot(a[1] - b[1]));
    }
    assert!(
        worst_m < 0.3e-3,
        "the board's homography is {:.3} mm off",
        worst_m * 1e3
    );
    eprintln!(
        "calibrate table --board: within {:.3} mm of the true homography",
        worst_m * 1e3
    );
}
