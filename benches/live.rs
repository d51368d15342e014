//! The live camera path at full rate (issue 12): a 1280x1024 MJPEG stream fed
//! in real time at 60 fps over the socket camera's framing, read the way the
//! daemon's capture reads it — decode on its own thread beside the tracking
//! ([`Pipelined`], frames shed when behind), tracking, the pass-through AVI
//! recording and the live estimate — against the same path with decode and
//! tracking on one thread. Prints, side by side, frames kept of frames fed and
//! the camera-to-estimate latency in frame periods (target: p99 <= 2).
//! Run with `cargo bench --bench live`.

use std::io::Write;
use std::os::unix::net::UnixListener;
use std::time::{Duration, Instant};

use opencv::core::{self, Vector};
use opencv::imgcodecs;
use tetherlab::clock::WallClock;
use tetherlab::filter::LiveEstimator;
use tetherlab::vision::avi::AviWriter;
use tetherlab::vision::pipeline::{Backlog, Pipelined};
use tetherlab::vision::socket::{encode_header, FrameHeader, SocketCamera};
use tetherlab::vision::source::FrameSource;
use tetherlab::vision::track::Tracker;
use tetherlab::vision::Calibration;

const FPS: f64 = 60.0;
const FRAMES: u64 = 600;

#[path = "common/frames.rs"]
mod frames;

/// Frame `k` of the shared scene as the camera sends it (JPEG, quality 90).
fn frame(k: u64) -> opencv::Result<Vec<u8>> {
    let img = frames::frame(k as usize, FPS)?;
    let mut buf = Vector::<u8>::new();
    imgcodecs::imencode(
        ".jpg",
        &img,
        &mut buf,
        &Vector::from_slice(&[imgcodecs::IMWRITE_JPEG_QUALITY, 90]),
    )?;
    Ok(buf.as_slice().to_vec())
}

struct Result {
    kept: u64,
    latency_ms: Vec<f64>,
}

/// Feeds the stream in real time and reads it as the daemon does.
fn run(jpegs: &[Vec<u8>], cal: &Calibration, pipelined: bool) -> anyhow::Result<Result> {
    let dir = tempfile::tempdir()?;
    let sock = dir.path().join("cam.sock");
    let listener = UnixListener::bind(&sock)?;
    let clock = WallClock::shared();
    let feed_clock = clock.clone();
    let frames = jpegs.to_vec();
    let feeder = std::thread::spawn(move || -> std::io::Result<()> {
        let (mut conn, _) = listener.accept()?;
        let start = Instant::now();
        for (k, j) in frames.iter().enumerate() {
            let due = Duration::from_secs_f64(k as f64 / FPS);
            if let Some(wait) = due.checked_sub(start.elapsed()) {
                std::thread::sleep(wait);
            }
            // Exposure = the moment the camera hands the frame over, on the host's clock.
            let h = FrameHeader {
                index: k as u64,
                t_s: feed_clock.now_s(),
                truth: None,
                len: j.len() as u32,
            };
            conn.write_all(&encode_header(&h))?;
            conn.write_all(j)?;
        }
        Ok(())
    });
    let path = sock.clone();
    let mut source: Box<dyn FrameSource> = if pipelined {
        Box::new(Pipelined::open(
            Box::new(move || Ok(Box::new(SocketCamera::connect(&path, Duration::from_secs(5))?) as _)),
            3,
            1,
            Backlog::Shed,
            None,
        )?)
    } else {
        Box::new(SocketCamera::connect(&path, Duration::from_secs(5))?)
    };
    let mut tracker = Tracker::new(cal, None)?;
    let mut avi = AviWriter::create(&dir.path().join("video.avi"), 1280, 1024, FPS)?;
    let mut est = LiveEstimator::new(0.5, 1e-6);
    let mut out = Result {
        kept: 0,
        latency_ms: Vec::new(),
    };
    while let Some(mut f) = source.next_frame()? {
        if let Some(j) = f.pixels.jpeg_data() {
            avi.write_jpeg(j)?;
        }
        let t = tracker.track_pixels(&mut f.pixels, f.t_s, f.index, None)?;
        std::hint::black_box(est.update(f.t_s, t.angles(cal.table.reel_m)[0]));
        out.latency_ms.push(1e3 * (clock.now_s() - f.t_s));
        out.kept += 1;
    }
    avi.finish()?;
    feeder.join().map_err(|_| anyhow::anyhow!("feeder panicked"))??;
    Ok(out)
}

fn pct(v: &[f64], q: f64) -> f64 {
    let mut v = v.to_vec();
    v.sort_by(f64::total_cmp);
    v.get(((v.len() as f64 - 1.0) * q).round() as usize)
        .copied()
        .unwrap_or(f64::NAN)
}

fn main() -> anyhow::Result<()> {
    core::set_num_threads(1)?;
    let cal = frames::calibration()?;
    let jpegs: Vec<Vec<u8>> = (0..FRAMES).map(frame).collect::<opencv::Result<_>>()?;
    let period_ms = 1e3 / FPS;
    println!(
        "1280x1024 MJPEG fed in real time at {FPS} fps, {FRAMES} frames ({:.0} ms per frame):",
        period_ms
    );
    for (name, pipelined) in [
        ("decode and tracking on one thread", false),
        ("decode pipelined beside tracking (the daemon)", true),
    ] {
        let r = run(&jpegs, &cal, pipelined)?;
        let p99 = pct(&r.latency_ms, 0.99);
        println!(
            "  {name}: kept {} of {FRAMES} ({:.0} %), camera-to-estimate p50 {:.1} / p99 {:.1} / max {:.1} ms = p99 {:.2} frame periods (target <= 2)",
            r.kept,
            100.0 * r.kept as f64 / FRAMES as f64,
            pct(&r.latency_ms, 0.5),
            p99,
            pct(&r.latency_ms, 1.0),
            p99 / period_ms
        );
    }
    Ok(())
}
