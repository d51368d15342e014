//! The synthetic 1280x1024 scene the vision benchmarks share: two red
//! markers moving on a dark table, blurred as a lens would, and the
//! calibration that sees them.

use opencv::core::{Mat, Point, Scalar, Size, CV_8UC3};
use opencv::imgproc;
use tetherlab::vision::Calibration;

/// Frame `k` of the scene at `fps`.
pub fn frame(k: usize, fps: f64) -> opencv::Result<Mat> {
    let mut img = Mat::new_rows_cols_with_default(1024, 1280, CV_8UC3, Scalar::new(20.0, 18.0, 16.0, 0.0))?;
    let t = k as f64 / fps;
    let c = Point::new((640.0 + 80.0 * (1.3 * t).sin()) as i32, 300);
    let s = Point::new((640.0 + 150.0 * (0.9 * t).sin()) as i32, 700);
    for p in [c, s] {
        imgproc::circle(
            &mut img,
            p,
            13,
            Scalar::new(40.0, 35.0, 220.0, 0.0),
            -1,
            imgproc::LINE_AA,
            0,
        )?;
    }
    let mut blurred = Mat::default();
    imgproc::gaussian_blur_def(&img, &mut blurred, Size::new(0, 0), 1.0)?;
    Ok(blurred)
}

/// A co-rotating camera over the scene.
pub fn calibration() -> anyhow::Result<Calibration> {
    Ok(Calibration::from_toml_str(
        "[camera]\nmounting = \"co-rotating\"\nwidth_px = 1280\nheight_px = 1024\n[table]\npixel_to_table = [[0.0, -0.0006, 0.7572], [-0.0006, 0.0, 0.384], [0.0, 0.0, 1.0]]\nreel_m = [0.70, 0.0]\n",
        "bench",
    )?)
}
