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
pub mod display;
pub mod events;
pub mod experiment;
pub mod rig;
pub mod rundir;
pub mod summary;
mod supervisor;
mod tasks;

use std::path::PathBuf;
use std::sync::Arc;

use crate::clock::Clock;
use crate::lockstep::Lockstep;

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
    /// The motion controller's serial device.
    pub port: PathBuf,
    /// The camera.
    pub camera: CameraEndpoint,
    /// A dry-run on the simulated rig (writes `truth.csv`).
    pub dry_run: bool,
    /// Simulator settings to record in `run.toml`.
    pub simulator: Vec<[String; 2]>,
    /// Show the live view on stderr.
    pub progress: bool,
    /// The host clock every time in the run is read from.
    pub clock: Clock,
    /// A lockstepped simulated MCU (`dry-run --fast`), whose virtual time `clock` is.
    pub pace: Option<Arc<Lockstep>>,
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
        self.summary.status == "completed"
    }
}

/// Runs the experiment in `dir` on a tokio runtime of its own. Errors
/// before any motion (connection, checks) are returned; a run that started
/// always returns its outcome, aborted or not, with every file closed.
pub fn execute(req: &RunRequest, dir: &RunDir) -> anyhow::Result<RunOutcome> {
    let rt = tokio::runtime::Builder::new_multi_thread()
        .worker_threads(2)
        .enable_all()
        .build()?;
    let summary = rt.block_on(supervisor::run(req, dir))?;
    Ok(RunOutcome {
        dir: dir.path.clone(),
        summary,
    })
}
