//! The synthetic camera's cost per 1280x1024 frame, side by side: rendering
//! (only the patches around the markers are redrawn over a background
//! blurred and noised once) against the JPEG encode that follows it, and the
//! frame budget at 60 fps. Run with `cargo bench -p hil-sim --bench camera`.

use std::time::Instant;

use hil_sim::camera::{Camera, CameraOptions, MarkerTruth};
use opencv::core::Vector;
use opencv::imgcodecs;
use tetherlab::vision::Calibration;

fn main() -> anyhow::Result<()> {
    opencv::core::set_num_threads(1)?;
    let cal = Calibration::load(&std::path::Path::new(env!("CARGO_MANIFEST_DIR")).join("../calibration/example.toml"))?;
    let cam = Camera::new(&cal, CameraOptions::default());
    let n = 240;
    let truth = |k: usize| MarkerTruth {
        t_s: k as f64 / 60.0,
        l1_m: 0.0,
        theta_rad: [0.0; 2],
        climber_m: [0.45 + 0.05 * (k as f64 / 30.0).sin(), 0.01],
        sub_m: [0.60, 0.02 * (k as f64 / 20.0).cos()],
        shaft_rad: 0.0,
    };
    let _ = cam.render(&truth(0), 0)?;
    let t = Instant::now();
    let mut frames = Vec::with_capacity(n);
    for k in 0..n {
        frames.push(cam.render(&truth(k), k as u64)?);
    }
    let render_ms = 1e3 * t.elapsed().as_secs_f64() / n as f64;
    let params = Vector::<i32>::from_slice(&[imgcodecs::IMWRITE_JPEG_QUALITY, 90]);
    let t = Instant::now();
    for f in &frames {
        let mut buf = Vector::<u8>::new();
        imgcodecs::imencode(".jpg", f, &mut buf, &params)?;
        std::hint::black_box(buf);
    }
    let encode_ms = 1e3 * t.elapsed().as_secs_f64() / n as f64;
    println!(
        "synthetic camera, {}x{} px: render {render_ms:.2} ms + JPEG encode {encode_ms:.2} ms = {:.2} ms per frame ({:.0} % of the 16.7 ms budget at 60 fps)",
        cal.camera.width_px,
        cal.camera.height_px,
        render_ms + encode_ms,
        100.0 * (render_ms + encode_ms) / (1e3 / 60.0)
    );
    Ok(())
}
