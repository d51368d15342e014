//! The rig daemon: one experiment, start to finish, as an explicit state
//! machine (connect, verify, slider, spin-up, release, transit, observe,
//! stop) whose every transition is logged. The same code runs the real rig
//! (`tetherlab run`) and the simulated one (`tetherlab dry-run`): only the
//! serial device and the camera endpoint differ.
//!
//! Tasks: the serial link's I/O thread; the streamer (the session's stream,
//! on tokio); camera capture and tracking on its own thread (OpenCV);
//! the live estimator and the operator view (tokio); the logger (a blocking
//! thread); and the supervisor (this module), which handles Ctrl-C (a
//! controlled stop) and faults (an emergency stop). Channels are bounded;
//! the display may drop samples, the logger never does: a logger that cannot
//! keep up is a fault that stops the run.

pub mod capture;
pub mod closed_loop;
pub mod display;
pub mod events;
pub mod executed;
pub mod experiment;
pub mod feed;
mod handler;
pub mod motion_record;
pub mod outcome;
pub mod records;
pub mod rig;
pub mod rundir;
pub mod summary;
mod supervisor;
mod task;

use std::path::PathBuf;
use std::sync::Arc;
use std::time::Duration;

pub use crate::vision::pipeline::Backlog;
pub use capture::Opener;

use crate::clock::Clock;
use crate::link::MotionLink;
use crate::lockstep::Lockstep;
use crate::vision::live::LiveCamera;
use crate::vision::paced::PacedRecording;
use crate::vision::socket::SocketCamera;

pub use outcome::{AbortReason, Refused, RunStatus, StopSource};
pub use rig::ResolvedRig;
pub use rundir::RunDir;
pub use summary::Summary;

use crate::profile::SampledProfile;
use crate::rig_config::CameraDevice;

/// Where frames come from.
#[derive(Debug, Clone, PartialEq)]
pub enum CameraEndpoint {
    /// A camera OpenCV opens (index, path or URL).
    Device(CameraDevice),
    /// A frame stream on a Unix socket (the simulated rig's camera).
    Socket(PathBuf),
    /// A recording played as a live camera, in real time at its own frame
    /// rate ([`crate::vision::paced::PacedRecording`]).
    Recording(PathBuf),
}

impl CameraEndpoint {
    /// The endpoint of a configured camera: a `unix:` path is a frame stream
    /// (the simulated rig's camera started by hand), anything else OpenCV opens.
    pub fn from_device(d: CameraDevice) -> Self {
        match d {
            CameraDevice::Path(p) if p.starts_with("unix:") => Self::Socket(PathBuf::from(&p["unix:".len()..])),
            d => Self::Device(d),
        }
    }
}

/// One experiment to run.
#[derive(Debug)]
pub struct RunRequest {
    /// The rig.
    pub rig: ResolvedRig,
    /// The profile file.
    pub profile_path: PathBuf,
    /// The profile.
    pub profile: SampledProfile,
    /// Run name.
    pub name: String,
    /// A dry-run on the simulated rig (writes `truth.csv`).
    pub dry_run: bool,
    /// Simulator settings to record in `run.toml`.
    pub simulator: Vec<[String; 2]>,
    /// Show the live view on stderr.
    pub progress: bool,
    /// A lockstepped simulated MCU (`dry-run --fast`); the link's clock is its virtual time.
    pub pace: Option<Arc<Lockstep>>,
    /// Re-plan the transit from the live angles (`--closed-loop`).
    pub closed_loop: Option<crate::closed_loop::LoopConfig>,
    /// How long the run's endpoints may take to come up: the simulated rig
    /// or QEMU to print its pty, the camera to give its first frame.
    pub start_timeout: Duration,
    /// The live monitor's hub (`--monitor`): the run publishes into it and
    /// takes its page's stop as Ctrl-C.
    pub monitor: Option<Arc<crate::monitor::Hub>>,
}

/// The default of [`RunRequest::start_timeout`]: a loaded lab PC starts a
/// simulator in well under a second, a camera in a few.
pub const START_TIMEOUT: Duration = Duration::from_secs(30);

impl RunRequest {
    /// `run` (the rig) or `dry-run` (the simulated rig), as the records name it.
    pub fn kind(&self) -> &'static str {
        if self.dry_run {
            "dry-run"
        } else {
            "run"
        }
    }
}

/// What a run talks to, chosen by its caller: `run` passes the rig's serial
/// device and camera, `dry-run` the simulated rig's, a test its doubles.
/// The run's clock is the link's ([`MotionLink::clock`]); a camera that
/// stamps frames in host time must use the same one.
pub struct Endpoints<L> {
    /// The motion controller, open.
    pub link: L,
    /// What it is, for `run.toml` and messages (its device path).
    pub link_name: String,
    /// Opens the camera on the capture thread.
    pub camera: Opener,
    /// What it is, for `run.toml` and the log.
    pub camera_name: String,
    /// What the camera's reader does while tracking is behind: a live
    /// camera sheds frames; a lockstep or manual-clock run keeps every one.
    pub backlog: Backlog,
    /// Whether the frames show this rig: a recording played as the camera
    /// does not, so a fixed camera's table angle comes from its fiducial,
    /// not from this rig's main-shaft telemetry.
    pub frames_show_the_rig: bool,
}

impl<L> std::fmt::Debug for Endpoints<L> {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.debug_struct("Endpoints")
            .field("link", &self.link_name)
            .field("camera", &self.camera_name)
            .finish()
    }
}

impl CameraEndpoint {
    /// How `run.toml` and the log name it.
    pub fn name(&self) -> String {
        match self {
            Self::Device(CameraDevice::Index(i)) => format!("index {i}"),
            Self::Device(CameraDevice::Path(p)) => p.clone(),
            Self::Socket(p) => format!("unix:{}", p.display()),
            Self::Recording(p) => format!("recording:{}", p.display()),
        }
    }

    /// Opens it on the capture thread; a live camera stamps its frames on
    /// `clock` (the run's); a socket is waited for up to `timeout`.
    pub fn opener(&self, rig: &ResolvedRig, clock: Clock, timeout: Duration) -> Opener {
        let cam = rig.config.camera.clone();
        match self.clone() {
            Self::Socket(p) => Box::new(move || Ok(Box::new(SocketCamera::connect(&p, timeout)?) as _)),
            Self::Recording(p) => Box::new(move || Ok(Box::new(PacedRecording::open(&p, clock)?) as _)),
            Self::Device(d) => Box::new(move || {
                let dev = match &d {
                    CameraDevice::Index(i) => Ok(*i),
                    CameraDevice::Path(p) => Err(p.as_str()),
                };
                Ok(Box::new(LiveCamera::open(dev, cam.width_px, cam.height_px, cam.fps, clock)?) as _)
            }),
        }
    }
}

/// How a run ended.
#[derive(Debug, Clone)]
pub struct RunOutcome {
    /// Its directory.
    pub dir: PathBuf,
    /// Its summary (also in `summary.json`).
    pub summary: Summary,
}

impl RunOutcome {
    /// The run completed.
    pub fn completed(&self) -> bool {
        self.summary.status == RunStatus::Completed
    }
}

/// Runs the experiment in `dir` on a tokio runtime of its own, over
/// `endpoints`. Errors before any motion (connection, checks) are returned;
/// a run that started always returns its outcome, aborted or not, with
/// every file closed. Whichever way it ends, `summary.json` says how: an
/// error no other reason covers ends the run as [`AbortReason::Host`].
pub fn execute<L: MotionLink + Send + 'static>(
    req: &RunRequest,
    dir: &RunDir,
    endpoints: Endpoints<L>,
) -> anyhow::Result<RunOutcome> {
    let mut summary = Summary::started(req.kind());
    summary.write(dir)?;
    let ran = tokio::runtime::Builder::new_multi_thread()
        .worker_threads(2)
        .enable_all()
        .build()
        .map_err(anyhow::Error::from)
        .and_then(|rt| rt.block_on(supervisor::run(req, dir, endpoints, &mut summary)));
    if let Some(hub) = &req.monitor {
        let status = if ran.is_err() && summary.status == RunStatus::Running {
            "aborted".to_string()
        } else {
            summary.status.to_string()
        };
        hub.publish(&crate::monitor::Update::End { status });
    }
    if let Err(e) = ran {
        if summary.status == RunStatus::Running {
            summary.end(Some(AbortReason::Host {
                detail: format!("{e:#}"),
            }));
        }
        if let Err(w) = summary.write(dir) {
            tracing::error!(error = %format!("{w:#}"), "cannot write the summary");
        }
        return Err(e);
    }
    Ok(RunOutcome {
        dir: dir.path.clone(),
        summary,
    })
}

/// A run whose endpoints did not start (the serial device, the simulated
/// rig, QEMU): records what was asked (`run.toml` without the controller's
/// identity, `profile.csv`, `calibration.toml`) and a `summary.json` that
/// says why ([`AbortReason::StartUp`]), and returns `e` with the directory
/// named. `endpoints` names what was to be opened, for `run.toml`.
pub fn not_started(req: &RunRequest, dir: &RunDir, endpoints: (&str, &str), e: anyhow::Error) -> anyhow::Error {
    let mut summary = Summary::started(req.kind());
    summary.end(Some(AbortReason::StartUp {
        detail: format!("{e:#}"),
    }));
    tracing::error!(error = %format!("{e:#}"), "the run's endpoints did not start");
    let recorded = dir
        .write("calibration.toml", &req.rig.calibration_text)
        .and_then(|()| experiment::record_request(req, dir, endpoints, None))
        .and_then(|()| summary.write(dir));
    if let Err(w) = recorded {
        tracing::error!(error = %format!("{w:#}"), "the run's record is incomplete");
    }
    e.context(format!("run directory: {}", dir.path.display()))
}
