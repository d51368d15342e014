//! Vision throughput on 1280x1024 frames, single-threaded, printed side by side:
//! one full-frame detection pass, the ROI tracker, OpenCV decode-only of a
//! 60 fps MJPG recording, and a full replay of the same file (decode + track +
//! filter) as a fraction of decode-only. Run with `cargo bench --bench vision`.

use std::time::Instant;

use opencv::core::{self, Mat, Size};
use opencv::prelude::*;
use opencv::videoio::{self, VideoCapture, VideoWriter};
use tetherlab::vision::detect::Detector;
use tetherlab::vision::jpeg::JpegDecoder;
use tetherlab::vision::pipeline::{self, Backlog, Pipelined};
use tetherlab::vision::replay::{replay, ReplayOptions};
use tetherlab::vision::source::{FrameSource, VideoFile};
use tetherlab::vision::track::Tracker;
use tetherlab::vision::Calibration;

const FRAMES: usize = 300;

#[path = "common/frames.rs"]
mod frames;

/// Replays `src` (track + filter) and returns frames per second.
fn replay_rate(src: &mut dyn FrameSource, cal: &Calibration) -> anyhow::Result<f64> {
    let t = Instant::now();
    let opts = ReplayOptions {
        cutoff_hz: 5.0,
        order: 4,
        tether_m: None,
    };
    let (rows, _) = replay(src, cal, &opts, None, None, |_, _| Ok(()))?;
    Ok(rows.len() as f64 / t.elapsed().as_secs_f64())
}

fn main() -> anyhow::Result<()> {
    core::set_num_threads(1)?;
    let cal = frames::calibration()?;
    let frames: Vec<Mat> = (0..FRAMES)
        .map(|k| frames::frame(k, 60.0))
        .collect::<opencv::Result<_>>()?;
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
    let backend = cap.get_backend_name().unwrap_or_default();
    // The same decoder held to one thread (FFmpeg otherwise decodes on every core):
    // OpenCV 4.6 passes this variable's options to FFmpeg when it opens a file.
    std::env::set_var("OPENCV_FFMPEG_CAPTURE_OPTIONS", "threads;1");
    let mut cap1 = VideoCapture::from_file(video.display().to_string().as_str(), videoio::CAP_ANY)?;
    std::env::remove_var("OPENCV_FFMPEG_CAPTURE_OPTIONS");
    let t = Instant::now();
    let mut n1 = 0;
    while cap1.read(&mut m)? {
        n1 += 1;
    }
    let decode1_fps = f64::from(n1) / t.elapsed().as_secs_f64();
    println!("decode only, {backend}: {decode_fps:.0} fps; held to one thread: {decode1_fps:.0} fps");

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
    let mut jpeg = JpegDecoder::new()?;
    let t = Instant::now();
    for j in &jpegs {
        std::hint::black_box(jpeg.decode(j.as_slice())?);
    }
    println!(
        "JpegDecoder (TurboJPEG; the live stream's and replay's decoder): {:.0} fps",
        jpegs.len() as f64 / t.elapsed().as_secs_f64()
    );

    // Replay's reader alone, one thread: the AVI's chunks, decoded, stamped.
    let mut src = VideoFile::open(&video, None)?;
    let (t, mut k) = (Instant::now(), 0);
    let mut dec = JpegDecoder::new()?;
    while let Some(mut f) = src.next_frame()? {
        std::hint::black_box(f.image(&mut dec)?);
        k += 1;
    }
    println!(
        "VideoFile decode-only, one thread (the AVI's chunks + JpegDecoder + frame times): {:.0} fps",
        f64::from(k) / t.elapsed().as_secs_f64()
    );
    // Tracking alone, on the decoded frames with their recorded times.
    let mut src = VideoFile::open(&video, None)?;
    let mut decoded = Vec::new();
    while let Some(mut f) = src.next_frame()? {
        let image = f.image(&mut dec)?.try_clone()?;
        decoded.push((image, f));
    }
    let mut tracker = Tracker::new(&cal, None)?;
    let t = Instant::now();
    for (image, f) in &decoded {
        std::hint::black_box(tracker.track(image, f.t_s, f.index)?);
    }
    let decoded_track_fps = decoded.len() as f64 / t.elapsed().as_secs_f64();
    let times: Vec<f64> = decoded.iter().take(4).map(|(_, f)| f.t_s).collect();
    println!("tracker on the decoded frames: {decoded_track_fps:.0} fps (frame times {times:?} s)");

    let replay_fps = replay_rate(&mut VideoFile::open(&video, None)?, &cal)?;
    // The same, as `tetherlab replay` runs it: decode on its own thread beside the tracking.
    let piped_fps = replay_rate(
        &mut Pipelined::wrap(
            VideoFile::open(&video, None)?,
            4,
            pipeline::one_per_core(),
            Backlog::Block,
            None,
        )?,
        &cal,
    )?;

    println!("full-frame detection (HSV + inRange + open + connected components): {full_fps:.0} fps");
    println!(
        "ROI tracker: {roi_fps:.0} fps ({:.1}x the full-frame pass)",
        roi_fps / full_fps
    );
    println!("decode only ({n} MJPG frames, {backend}): {decode_fps:.0} fps; held to one thread: {decode1_fps:.0} fps");
    println!(
        "replay single-threaded (decode + track + filter): {replay_fps:.0} fps = {:.0} % of single-threaded decode-only",
        100.0 * replay_fps / decode1_fps
    );
    println!(
        "replay, decode pipelined beside tracking (as `tetherlab replay`): {piped_fps:.0} fps = {:.0} % of single-threaded decode-only (target >= 100 %)",
        100.0 * piped_fps / decode1_fps
    );
    Ok(())
}
