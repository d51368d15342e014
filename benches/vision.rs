//! Vision throughput on 1280x1024 frames, single-threaded, printed side by side:
//! one full-frame detection pass, the ROI tracker, OpenCV decode-only of a
//! 60 fps MJPG recording, and a full replay of the same file (decode + track +
//! filter) as a fraction of decode-only. Run with `cargo bench --bench vision`.

use std::time::Instant;

use opencv::core::{self, Mat, Point, Scalar, Size, CV_8UC3};
use opencv::imgproc;
use opencv::prelude::*;
use opencv::videoio::{self, VideoCapture, VideoWriter};
use tetherlab::vision::detect::Detector;
use tetherlab::vision::pipeline::{Backlog, Pipelined};
use tetherlab::vision::replay::{replay, ReplayOptions};
use tetherlab::vision::source::{FrameSource, VideoFile};
use tetherlab::vision::track::Tracker;
use tetherlab::vision::Calibration;

const FRAMES: usize = 300;

fn frame(k: usize) -> opencv::Result<Mat> {
    let mut img = Mat::new_rows_cols_with_default(1024, 1280, CV_8UC3, Scalar::new(20.0, 18.0, 16.0, 0.0))?;
    let t = k as f64 / 60.0;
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
    let mut noisy = Mat::default();
    imgproc::gaussian_blur_def(&img, &mut noisy, Size::new(0, 0), 1.0)?;
    Ok(noisy)
}

fn main() -> anyhow::Result<()> {
    core::set_num_threads(1)?;
    let cal = Calibration::from_toml_str(
        "[camera]\nmounting = \"co-rotating\"\nwidth_px = 1280\nheight_px = 1024\n[table]\npixel_to_table = [[0.0, -0.0006, 0.7572], [-0.0006, 0.0, 0.384], [0.0, 0.0, 1.0]]\nreel_m = [0.70, 0.0]\n",
        "bench",
    )?;
    let frames: Vec<Mat> = (0..FRAMES).map(frame).collect::<opencv::Result<_>>()?;
    let dir = tempfile::tempdir()?;
    let video = dir.path().join("video.avi");
    let mut w = VideoWriter::new(
        video.display().to_string(),
        VideoWriter::fourcc('M', 'J', 'P', 'G')?,
        60.0,
        Size::new(1280, 1024),
        true,
    )?;
    for f in &frames {
        w.write(f)?;
    }
    w.release()?;

    let mut det = Detector::new(&cal.markers)?;
    let t = Instant::now();
    for f in &frames {
        std::hint::black_box(det.detect(f, None)?);
    }
    let full_fps = FRAMES as f64 / t.elapsed().as_secs_f64();

    let mut tracker = Tracker::new(&cal, None)?;
    tracker.track(&frames[0], 0.0, 0)?;
    let t = Instant::now();
    for (k, f) in frames.iter().enumerate().skip(1) {
        std::hint::black_box(tracker.track(f, k as f64 / 60.0, k as u64)?);
    }
    let roi_fps = (FRAMES - 1) as f64 / t.elapsed().as_secs_f64();

    let mut cap = VideoCapture::from_file(video.display().to_string().as_str(), videoio::CAP_ANY)?;
    let mut m = Mat::default();
    let t = Instant::now();
    let mut n = 0;
    while cap.read(&mut m)? {
        n += 1;
    }
    let decode_fps = f64::from(n) / t.elapsed().as_secs_f64();

    // imdecode (the live socket camera's decoder) on the same frames as JPEG.
    let jpegs: Vec<opencv::core::Vector<u8>> = frames
        .iter()
        .map(|f| {
            let mut b = opencv::core::Vector::<u8>::new();
            opencv::imgcodecs::imencode(
                ".jpg",
                f,
                &mut b,
                &opencv::core::Vector::from_slice(&[opencv::imgcodecs::IMWRITE_JPEG_QUALITY, 95]),
            )
            .map(|_| b)
        })
        .collect::<opencv::Result<_>>()?;
    let t = Instant::now();
    for j in &jpegs {
        std::hint::black_box(opencv::imgcodecs::imdecode(j, opencv::imgcodecs::IMREAD_COLOR)?);
    }
    println!("imdecode: {:.0} fps", jpegs.len() as f64 / t.elapsed().as_secs_f64());

    // Tracking alone, on the decoded frames with their recorded times.
    let mut src = VideoFile::open(&video, None)?;
    let mut decoded = Vec::new();
    let t = Instant::now();
    while let Some(f) = src.next_frame()? {
        decoded.push(f);
    }
    println!(
        "VideoFile (decode + frame times): {:.0} fps",
        decoded.len() as f64 / t.elapsed().as_secs_f64()
    );
    let mut tracker = Tracker::new(&cal, None)?;
    let t = Instant::now();
    for f in &decoded {
        std::hint::black_box(tracker.track(&f.image, f.t_s, f.index)?);
    }
    let decoded_track_fps = decoded.len() as f64 / t.elapsed().as_secs_f64();
    let times: Vec<f64> = decoded.iter().take(4).map(|f| f.t_s).collect();
    println!("tracker on the decoded frames: {decoded_track_fps:.0} fps (frame times {times:?} s)");

    let mut src = VideoFile::open(&video, None)?;
    let t = Instant::now();
    let (rows, _) = replay(
        &mut src,
        &cal,
        &ReplayOptions {
            cutoff_hz: 5.0,
            order: 4,
            tether_m: None,
        },
        |_, _| Ok(()),
    )?;
    let replay_fps = rows.len() as f64 / t.elapsed().as_secs_f64();

    // The same, as `tetherlab replay` runs it: decode on its own thread beside the tracking.
    let src = Pipelined::wrap(VideoFile::open(&video, None)?, 4, Backlog::Block)?;
    let mut src = src;
    let t = Instant::now();
    let (rows, _) = replay(
        &mut src,
        &cal,
        &ReplayOptions {
            cutoff_hz: 5.0,
            order: 4,
            tether_m: None,
        },
        |_, _| Ok(()),
    )?;
    let piped_fps = rows.len() as f64 / t.elapsed().as_secs_f64();

    println!("full-frame detection (HSV + inRange + open + connected components): {full_fps:.0} fps");
    println!(
        "ROI tracker: {roi_fps:.0} fps ({:.1}x the full-frame pass)",
        roi_fps / full_fps
    );
    println!("decode only ({n} MJPG frames): {decode_fps:.0} fps");
    println!(
        "replay single-threaded (decode + track + filter): {replay_fps:.0} fps = {:.0} % of decode-only",
        100.0 * replay_fps / decode_fps
    );
    println!(
        "replay, decode pipelined beside tracking (as `tetherlab replay`): {piped_fps:.0} fps = {:.0} % of decode-only (target >= 100 %)",
        100.0 * piped_fps / decode_fps
    );
    Ok(())
}
