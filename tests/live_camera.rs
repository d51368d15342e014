//! The real-camera path, `LiveCamera`, on a live source that runs at its own
//! frame rate: GStreamer's `videotestsrc` (Debian's OpenCV has the GStreamer
//! backend; `scripts/setup` installs the plugin). Frames go through the
//! daemon's capture exactly as a camera's would: host-clock stamps taken when
//! the driver hands each frame over, decode on the reader thread, and the
//! host -> MCU -> run-time mapping of the run clock into `frame_times.csv`.

use std::sync::Arc;

use tetherlab::clock::{Clock, RunClock, WallClock};
use tetherlab::daemon::capture::{self, CaptureRow, Shared};
use tetherlab::daemon::rundir::LogMsg;
use tetherlab::vision::live::LiveCamera;
use tetherlab::vision::pipeline::Backlog;
use tetherlab::vision::source::{FrameClock, FrameSource};
use tetherlab::vision::Calibration;

const FPS: f64 = 30.0;
const FRAMES: u32 = 45;

fn pipeline() -> String {
    format!(
        "videotestsrc is-live=true num-buffers={FRAMES} ! video/x-raw,format=BGR,width=320,height=240,framerate={}/1 ! appsink",
        FPS as u32
    )
}

fn open(clock: Clock) -> LiveCamera {
    LiveCamera::open(Err(pipeline().as_str()), 320, 240, FPS, clock)
        .unwrap_or_else(|e| panic!("{e}: is gstreamer1.0-plugins-base installed (scripts/setup)?"))
}

#[test]
fn a_live_camera_delivers_frames_at_its_rate_stamped_on_the_host_clock() {
    let clock = WallClock::shared();
    let mut cam = open(clock.clone());
    assert_eq!(cam.clock(), FrameClock::Host);
    let before = clock.now_s();
    let mut times = Vec::new();
    while let Some(f) = cam.next_frame().expect("frame") {
        assert_eq!(f.pixels.size(), (320, 240));
        assert_eq!(f.index, times.len() as u64, "no frame lost on an idle reader");
        times.push(f.t_s);
    }
    let after = clock.now_s();
    assert_eq!(times.len(), FRAMES as usize);
    assert!(
        times[0] >= before && times[times.len() - 1] <= after,
        "stamps on the run's clock"
    );
    // A live source paces itself: the mean spacing is its frame period.
    let mean = (times[times.len() - 1] - times[0]) / (times.len() - 1) as f64;
    assert!((mean * FPS - 1.0).abs() < 0.1, "mean spacing {mean} s at {FPS} fps");
}

#[test]
fn the_capture_maps_a_live_cameras_host_times_through_the_clock_fit_to_run_time() {
    let clock = WallClock::shared();
    let cal = Calibration::from_toml_str(
        "[camera]\nmounting = \"co-rotating\"\nwidth_px = 320\nheight_px = 240\n[table]\npixel_to_table = [[0.0, -0.002, 0.5], [-0.002, 0.0, 0.3], [0.0, 0.0, 1.0]]\nreel_m = [0.70, 0.0]\n",
        "test",
    )
    .expect("calibration");
    // An MCU clock at 1 MHz running twice as fast as the host (a fast dry-run),
    // 3 s ahead, with the transit at MCU 3.5 s: run time = 2 host_s + 3 - 3.5.
    let run_clock = RunClock {
        transit_start_clock: 3.5e6,
        clock_hz: 1e6,
        fit: tetherlab::clock::ClockFit {
            offset_ticks: 3e6,
            ticks_per_s: 2e6,
        },
    };
    let shared = Arc::new(Shared::new());
    *shared.run_clock.lock().expect("lock") = Some(run_clock);
    shared.set_from(f64::NEG_INFINITY);
    let dir = tempfile::tempdir().expect("tmp");
    let (log_tx, mut log_rx) = tokio::sync::mpsc::channel::<LogMsg>(1024);
    let (live_tx, _live_rx) = tokio::sync::mpsc::channel::<CaptureRow>(1024);
    let (ready_tx, _ready_rx) = tokio::sync::oneshot::channel();
    let cam_clock = clock.clone();
    let before = clock.now_s();
    let handle = capture::CaptureTask {
        open: Box::new(move || Ok(Box::new(open(cam_clock)) as _)),
        backlog: Backlog::Shed,
        shaft_from_telemetry: true,
        cal,
        tether_m: 0.8,
        fps: FPS,
        dir: dir.path().to_path_buf(),
        shared: shared.clone(),
        log: log_tx,
        live: live_tx,
        monitor: None,
    }
    .spawn(ready_tx)
    .expect("capture");
    let report = handle.join().expect("capture thread");
    let after = clock.now_s();
    // The source ends after its last buffer: the capture says so and keeps what it had.
    assert!(
        report.error.as_deref().is_some_and(|e| e.contains("ended")),
        "{:?}",
        report.error
    );
    let mut rows = Vec::new();
    while let Ok(m) = log_rx.try_recv() {
        if let LogMsg::Frame(r) = m {
            rows.push(r);
        }
    }
    assert!(
        rows.len() + report.shed as usize >= FRAMES as usize - 2,
        "{} rows",
        rows.len()
    );
    for r in &rows {
        let t_run = r.track.t_s;
        assert!((t_run - run_clock.run_s_of_host(r.exposure_host_s)).abs() < 1e-9);
        assert!(
            t_run >= 2.0 * before - 0.5 && t_run <= 2.0 * after - 0.5,
            "run time {t_run} outside [{}, {}]",
            2.0 * before - 0.5,
            2.0 * after - 0.5
        );
    }
    // The run-time spacing is the frame period times the fitted rate (2).
    let n = rows.len();
    let mean = (rows[n - 1].track.t_s - rows[0].track.t_s) / (n - 1) as f64;
    assert!((mean * FPS / 2.0 - 1.0).abs() < 0.1, "run-time spacing {mean} s");
    let times = std::fs::read_to_string(dir.path().join("frame_times.csv")).expect("frame_times.csv");
    assert_eq!(times.lines().count(), n + 1, "one line per recorded frame");
}
