//! Camera capture and live tracking on a dedicated thread (OpenCV never runs
//! on the async executor): frames are put on the run's time axis, recorded
//! (`video.avi`, `frame_times.csv`), tracked, and handed to the logger (never
//! dropped: a full channel is a fault) and to the live estimator (may drop).

use std::path::{Path, PathBuf};
use std::sync::atomic::{AtomicBool, AtomicU64, Ordering};
use std::sync::{Arc, Mutex};

use anyhow::Context;
use opencv::core::{Size, Vector};
use opencv::imgcodecs;
use tokio::sync::mpsc::error::TrySendError;
use tokio::sync::{mpsc, oneshot};

pub use super::records::CaptureRow;
use super::records::LogMsg;
use crate::csv_rows::{self, run::FrameTimeRow};
use crate::vision::avi::AviWriter;
use crate::vision::fixed::ShaftAngles;
use crate::vision::pipeline::{Backlog, Pipelined};
use crate::vision::pixels::Pixels;
use crate::vision::source::{Frame, FrameClock, FrameSource};
use crate::vision::track::{Lookahead, Tracker};
use crate::vision::Calibration;

use super::outcome::AbortReason;
pub use crate::clock::RunClock;

/// State shared between the capture thread and the supervisor.
#[derive(Debug, Default)]
pub struct Shared {
    /// Known once the motion is planned.
    pub run_clock: Mutex<Option<RunClock>>,
    /// Record frames from this run time [s] (the spin-up start; `f64` bits).
    from_bits: AtomicU64,
    /// Stop after this run time [s] (`f64` bits; infinity until known).
    until_bits: AtomicU64,
    /// Stop now.
    pub stop: AtomicBool,
    /// Where the operator's controlled stop came from, once one did.
    pub stopped_from: std::sync::OnceLock<super::StopSource>,
    /// The first fault the supervisor must act on: a channel it selects on.
    fault: tokio::sync::watch::Sender<Option<AbortReason>>,
    /// The main shaft's telemetry, for a fixed camera's table angle.
    pub shaft: ShaftFeed,
}

/// Main-shaft angles `(run time [s], shaft angle [rad])` from the streamer's
/// telemetry handler to the capture thread: the handler never waits (an
/// unbounded channel), the capture thread waits for the sample after a frame.
#[derive(Debug)]
pub struct ShaftFeed {
    tx: std::sync::mpsc::Sender<(f64, f64)>,
    rx: Mutex<Option<std::sync::mpsc::Receiver<(f64, f64)>>>,
}

impl Default for ShaftFeed {
    fn default() -> Self {
        let (tx, rx) = std::sync::mpsc::channel();
        Self {
            tx,
            rx: Mutex::new(Some(rx)),
        }
    }
}

impl ShaftFeed {
    /// One telemetry sample (never blocks).
    pub fn send(&self, t_s: f64, shaft_rad: f64) {
        let _ = self.tx.send((t_s, shaft_rad));
    }
}

/// How long a fixed camera's frame waits for the telemetry after it (wall
/// time) before its table angle is extrapolated from the two latest samples.
const SHAFT_WAIT: std::time::Duration = std::time::Duration::from_secs(1);

/// The capture thread's view of the main shaft.
struct Shaft {
    rx: Option<std::sync::mpsc::Receiver<(f64, f64)>>,
    angles: ShaftAngles,
    extrapolated: u64,
}

impl Shaft {
    /// The shaft feed's receiving end, for a fixed camera only: dropping it
    /// otherwise makes the telemetry handler's sends fail instead of piling up.
    fn of(shared: &Shared, cal: &Calibration, from_telemetry: bool) -> Self {
        Self {
            rx: shared
                .shaft
                .rx
                .lock()
                .ok()
                .and_then(|mut r| r.take())
                .filter(|_| cal.fixed.is_some() && from_telemetry),
            angles: ShaftAngles::default(),
            extrapolated: 0,
        }
    }

    /// Warns of the frames whose table angle had to be extrapolated.
    fn report(&self) {
        if self.extrapolated > 0 {
            tracing::warn!(
                frames = self.extrapolated,
                "a fixed camera's table angle was extrapolated: the main-shaft telemetry came more than 1 s late"
            );
        }
    }

    /// The shaft angle at run time `t_s`, once telemetry has passed it.
    fn at(&mut self, t_s: f64) -> Option<f64> {
        let waiting = crate::clock::Stopwatch::start();
        while let Some(rx) = &self.rx {
            if self.angles.last_s().is_some_and(|l| l >= t_s) {
                break;
            }
            match rx.recv_timeout(waiting.left(SHAFT_WAIT)) {
                Ok((t, a)) => self.angles.push(t, a),
                Err(std::sync::mpsc::RecvTimeoutError::Timeout) => {
                    self.extrapolated += 1;
                    break;
                }
                Err(std::sync::mpsc::RecvTimeoutError::Disconnected) => self.rx = None,
            }
        }
        self.angles.at(t_s)
    }
}

impl Shared {
    /// New shared state.
    pub fn new() -> Self {
        let s = Self::default();
        s.set_until(f64::INFINITY);
        s
    }

    /// Sets the first run time to record [s].
    pub fn set_from(&self, t_s: f64) {
        self.from_bits.store(t_s.to_bits(), Ordering::SeqCst);
    }

    /// The first run time to record [s].
    pub fn from_s(&self) -> f64 {
        f64::from_bits(self.from_bits.load(Ordering::SeqCst))
    }

    /// Sets the last run time to record [s].
    pub fn set_until(&self, t_s: f64) {
        self.until_bits.store(t_s.to_bits(), Ordering::SeqCst);
    }

    /// The last run time to record [s].
    pub fn until_s(&self) -> f64 {
        f64::from_bits(self.until_bits.load(Ordering::SeqCst))
    }

    /// Records a fault (the first one wins) and wakes whoever waits for one.
    pub fn raise(&self, reason: AbortReason) {
        self.fault.send_if_modified(|f| {
            let first = f.is_none();
            f.get_or_insert(reason);
            first
        });
    }

    /// The first fault raised, if any.
    pub fn fault(&self) -> Option<AbortReason> {
        self.fault.borrow().clone()
    }

    /// Faults as they are raised.
    pub fn faults(&self) -> tokio::sync::watch::Receiver<Option<AbortReason>> {
        self.fault.subscribe()
    }
}

/// What the capture thread saw.
#[derive(Debug, Clone, Default)]
pub struct CaptureReport {
    /// Frames recorded and tracked.
    pub frames: u64,
    /// Frames read before the spin-up (not part of the run).
    pub before_run: u64,
    /// Gaps `(after_frame, missing)`.
    pub gaps: Vec<(u64, u64)>,
    /// Live-estimator samples dropped (display only).
    pub live_dropped: u64,
    /// Frames dropped undecoded because tracking was behind (they are in `gaps` too).
    pub shed: u64,
    /// Why capture ended early, if it did.
    pub error: Option<String>,
}

/// Opens a camera on its reader thread.
pub type Opener = crate::vision::pipeline::OpenSource;

/// The capture thread's task: the camera to open, what to track with, and
/// the channels it owns the sending ends of.
pub struct CaptureTask {
    /// Opens the camera on the capture thread.
    pub open: Opener,
    /// What the reader does while tracking is behind.
    pub backlog: Backlog,
    /// A fixed camera's table angle from the main-shaft telemetry (else
    /// from the frames' fiducial: a recording played as the camera).
    pub shaft_from_telemetry: bool,
    /// The camera's calibration.
    pub cal: Calibration,
    /// Tether length L [m], for the tracker's identity check.
    pub tether_m: f64,
    /// The camera's frame rate [Hz].
    pub fps: f64,
    /// The run directory (`video.avi`, `frame_times.csv`).
    pub dir: PathBuf,
    /// The run clock, the recording window, stop and faults.
    pub shared: Arc<Shared>,
    /// To the logger: every tracked frame (never dropped: a full logger is a fault).
    pub log: mpsc::Sender<LogMsg>,
    /// To the live estimator (dropped when it is behind: display only).
    pub live: mpsc::Sender<CaptureRow>,
    /// To the live monitor's pages (`--monitor`).
    pub monitor: Option<super::feed::FrameFeed>,
}

impl std::fmt::Debug for CaptureTask {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.debug_struct("CaptureTask")
            .field("dir", &self.dir)
            .field("fps", &self.fps)
            .finish()
    }
}

impl CaptureTask {
    /// Starts the thread: it opens the camera, says on `ready` whether it
    /// streams, then records and tracks every frame in the run's window.
    pub fn spawn(
        self,
        ready: oneshot::Sender<anyhow::Result<()>>,
    ) -> std::io::Result<std::thread::JoinHandle<CaptureReport>> {
        std::thread::Builder::new().name("capture".into()).spawn(move || {
            let mut report = CaptureReport::default();
            let mut ready = Some(ready);
            let shared = self.shared.clone();
            if let Err(e) = self.run(&mut ready, &mut report) {
                let msg = format!("{e:#}");
                if let Some(r) = ready.take() {
                    let _ = r.send(Err(e));
                } else {
                    tracing::error!(error = %msg, "camera capture failed");
                    shared.raise(AbortReason::Camera {
                        detail: format!("capture failed: {msg}"),
                    });
                }
                report.error = Some(msg);
            }
            report
        })
    }

    fn run(
        self,
        ready: &mut Option<oneshot::Sender<anyhow::Result<()>>>,
        report: &mut CaptureReport,
    ) -> anyhow::Result<()> {
        let Self {
            open,
            backlog,
            shaft_from_telemetry,
            cal,
            tether_m,
            fps,
            dir,
            shared,
            log,
            live,
            monitor,
        } = self;
        let (cal, shared) = (&cal, &*shared);
        let lookahead = Lookahead::new();
        let (mut source, first) = open_camera(open, backlog, &lookahead, cal)?;
        let clock = source.clock();
        let (w, h) = first.pixels.size();
        if let Some(r) = ready.take() {
            let _ = r.send(Ok(()));
        }
        let mut tracker = Tracker::new(cal, Some(tether_m))?;
        tracker.publish_to(lookahead);
        let mut shaft = Shaft::of(shared, cal, shaft_from_telemetry);
        let mut rec = Recorder::new(&dir, fps, Size::new(w, h));
        let mut prev: Option<(u64, f64)> = None;
        let mut shed_before: Option<u64> = None;
        let mut next: Option<Frame> = Some(first);
        loop {
            let frame = match next.take() {
                Some(f) => f,
                None => source.next_frame()?.context("the camera stream ended")?,
            };
            if shared.stop.load(Ordering::SeqCst) {
                break;
            }
            let Some((t_run, exposure_host_s)) = frame_time(shared, &frame, clock) else {
                warm_up(&mut tracker, frame);
                report.before_run += 1;
                continue;
            };
            if t_run > shared.until_s() {
                break;
            }
            // Frames shed before the run's window are not the run's (nor in its gaps).
            shed_before.get_or_insert_with(|| source.shed());
            count_gap(fps, prev, &frame, t_run, report);
            prev = Some((frame.index, t_run));
            rec.write(&frame, t_run)?;
            let shaft_rad = cal.fixed.as_ref().and_then(|_| shaft.at(t_run));
            let mut frame = frame;
            // The tracker's own time is the camera's (before the run as in it);
            // the row's is the run's.
            let mut track = tracker.track_pixels(&mut frame.pixels, frame.t_s, frame.index, shaft_rad)?;
            track.t_s = t_run;
            let row = CaptureRow {
                track,
                raw: track.angles(cal.table.reel_m),
                truth: frame.truth,
                exposure_host_s,
            };
            report.frames += 1;
            if let Some(m) = &monitor {
                m.frame(&frame.pixels, &row);
            }
            if !deliver((&log, &live, shared), row, report) {
                break;
            }
        }
        report.shed = source
            .shed()
            .saturating_sub(shed_before.unwrap_or_else(|| source.shed()));
        shaft.report();
        rec.finish()
    }
}

/// The camera opened on its reader thread, three frames ahead of the
/// tracking here, one readier decoding each frame's predicted regions
/// meanwhile (the other core belongs to the link and the tracking); and its
/// first frame, whose size must be the calibration's.
fn open_camera(
    open: Opener,
    backlog: Backlog,
    lookahead: &Lookahead,
    cal: &Calibration,
) -> anyhow::Result<(Pipelined, Frame)> {
    // OpenCV's thread pool costs more than it gives on the tracking's small regions.
    opencv::core::set_num_threads(1)?;
    let mut source = Pipelined::open(open, 3, 1, backlog, Some(lookahead.clone()))?;
    let first = source.next_frame()?.context("the camera gave no frame")?;
    let (w, h) = first.pixels.size();
    anyhow::ensure!(
        (w, h) == (cal.camera.width_px as i32, cal.camera.height_px as i32),
        "the camera gives {w}x{h} px frames but the calibration says camera.width_px x camera.height_px = {}x{}",
        cal.camera.width_px,
        cal.camera.height_px
    );
    Ok((source, first))
}

/// A frame before the run: not the run's, but tracked, so that the markers
/// are found (a search of the whole frame) before the recording starts. One
/// that does not decode is not the run's error.
fn warm_up(tracker: &mut Tracker, mut frame: Frame) {
    if let Err(e) = tracker.track_pixels(&mut frame.pixels, frame.t_s, frame.index, None) {
        tracing::debug!(frame = frame.index, error = %e, "a frame before the run was not tracked");
    }
}

/// Frames missing before `frame` (by number or by time at `fps`), recorded as a gap.
fn count_gap(fps: f64, prev: Option<(u64, f64)>, frame: &Frame, t_run: f64, report: &mut CaptureReport) {
    let Some((pi, pt)) = prev else { return };
    let by_number = frame.index.saturating_sub(pi + 1);
    let by_time = (((t_run - pt) * fps).round() as i64 - 1).max(0) as u64;
    let missing = by_number.max(by_time);
    if missing > 0 {
        tracing::warn!(after_frame = pi, missing, t_s = t_run, "camera frames missing");
        report.gaps.push((pi, missing));
    }
}

/// Hands a tracked frame to the logger (a full logger is a fault) and
/// the estimator (dropped when it is behind); `false` once the logger is gone.
fn deliver(
    (log, live, shared): (&mpsc::Sender<LogMsg>, &mpsc::Sender<CaptureRow>, &Shared),
    row: CaptureRow,
    report: &mut CaptureReport,
) -> bool {
    match log.try_send(LogMsg::Frame(row)) {
        Ok(()) => {}
        Err(TrySendError::Full(_)) => shared.raise(AbortReason::Logger {
            detail: "it cannot keep up with the camera: stopping rather than losing data".into(),
        }),
        Err(TrySendError::Closed(_)) => return false,
    }
    if live.try_send(row).is_err() {
        report.live_dropped += 1;
    }
    true
}

/// A frame's run time and exposure in host seconds, once the run clock is
/// known and the frame is inside the recording window's start.
fn frame_time(shared: &Shared, frame: &Frame, clock: FrameClock) -> Option<(f64, f64)> {
    let tb = shared.run_clock.lock().ok().and_then(|g| *g)?;
    let (t_run, exposure_host_s) = match clock {
        FrameClock::Mcu => {
            let mcu = frame.t_s * tb.clock_hz;
            (tb.run_s_of_mcu(mcu), tb.host_s_of_mcu(mcu))
        }
        FrameClock::Host | FrameClock::Recording => (tb.run_s_of_host(frame.t_s), frame.t_s),
    };
    (t_run >= shared.from_s()).then_some((t_run, exposure_host_s))
}

/// `video.avi` (MJPEG AVI; a camera's own JPEG is stored as it is, other
/// frames are compressed at quality 95) and `frame_times.csv`, flushed per frame.
struct Recorder {
    path: PathBuf,
    fps: f64,
    size: Size,
    video: Option<AviWriter>,
    times: Option<csv::Writer<std::io::BufWriter<std::fs::File>>>,
}

impl Recorder {
    fn new(dir: &Path, fps: f64, size: Size) -> Self {
        Self {
            path: dir.to_path_buf(),
            fps,
            size,
            video: None,
            times: None,
        }
    }

    fn write(&mut self, f: &Frame, t_run: f64) -> anyhow::Result<()> {
        if self.video.is_none() {
            let video = self.path.join("video.avi");
            let (w, h) = (self.size.width as u32, self.size.height as u32);
            self.video = Some(
                AviWriter::create(&video, w, h, self.fps)
                    .with_context(|| format!("cannot create {}", video.display()))?,
            );
            self.times = Some(csv_rows::create::<FrameTimeRow>(&self.path.join("frame_times.csv"))?);
        }
        if let (Some(v), Some(t)) = (self.video.as_mut(), self.times.as_mut()) {
            match &f.pixels {
                Pixels::Jpeg(_) => v.write_jpeg(f.pixels.jpeg_data().unwrap_or_default())?,
                Pixels::Image(image) | &Pixels::Borrowed(image) => {
                    let mut buf = Vector::<u8>::new();
                    let params = Vector::<i32>::from_slice(&[imgcodecs::IMWRITE_JPEG_QUALITY, 95]);
                    imgcodecs::imencode(".jpg", image, &mut buf, &params)?;
                    v.write_jpeg(buf.as_slice())?;
                }
            }
            t.serialize(FrameTimeRow {
                frame: f.index,
                t_s: t_run,
            })?;
            t.flush()?;
        }
        Ok(())
    }

    fn finish(&mut self) -> anyhow::Result<()> {
        if let Some(v) = self.video.take() {
            v.finish()?;
        }
        if let Some(mut t) = self.times.take() {
            t.flush()?;
        }
        Ok(())
    }
}
