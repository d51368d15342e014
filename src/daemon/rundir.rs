//! The run directory `runs/<UTC>-<name>/` and the logger that fills it as the
//! run goes: every file is appended and flushed as data arrives, so a crash
//! or an abort leaves everything acquired so far readable.

use std::fs::File;
use std::path::{Path, PathBuf};

use anyhow::Context;
use firmware_protocol::message::Axis;
use sha2::{Digest, Sha256};
use tokio::sync::mpsc;

use super::records::CaptureRow;
pub use super::records::LogMsg;
use crate::csv_rows::run::MotionRow;
use crate::csv_rows::{
    self,
    run::{TelemetryRow, TrackingRow, TruthRow},
};
use crate::link::session::Telemetry;

/// A run's directory.
#[derive(Debug, Clone)]
pub struct RunDir {
    /// Its path.
    pub path: PathBuf,
    /// The host's lock on it (`host.lock`), held while the run lives: a
    /// reader that can take it knows a `running` run's host is gone.
    _host: Option<std::sync::Arc<File>>,
}

/// File name of the host's lock in a run directory.
const HOST_LOCK: &str = "host.lock";

/// A run directory whose host died before it ended (`summary.json` says
/// `running` and nobody holds its lock).
#[derive(Debug, Clone, PartialEq, serde::Serialize)]
pub struct Interrupted {
    /// When its last record was written (UTC, RFC 3339): the newest file in it.
    pub last_record_utc: String,
}

impl std::fmt::Display for Interrupted {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        write!(
            f,
            "the run was interrupted: its host died before it ended (last record {})",
            self.last_record_utc
        )
    }
}

/// Whether the run in `dir` was interrupted (its host died mid-run); `None`
/// for a run that ended, one still running, or a directory without a summary.
pub fn interrupted(dir: &Path) -> Option<Interrupted> {
    let summary = std::fs::read_to_string(dir.join("summary.json")).ok()?;
    let status = serde_json::from_str::<serde_json::Value>(&summary).ok()?["status"].clone();
    if status != "running" {
        return None;
    }
    // A live host holds the lock; a dead one's lock went with it (or never was).
    if let Ok(f) = File::open(dir.join(HOST_LOCK)) {
        if f.try_lock().is_err() {
            return None;
        }
    }
    let newest = std::fs::read_dir(dir)
        .ok()?
        .filter_map(|e| e.ok()?.metadata().ok()?.modified().ok())
        .max()?;
    Some(Interrupted {
        last_record_utc: humantime::format_rfc3339_seconds(newest).to_string(),
    })
}

impl RunDir {
    /// Creates `<runs_dir>/<UTC time>-<name>/` (a new one: never reuses a directory).
    pub fn create(runs_dir: &Path, name: &str) -> anyhow::Result<Self> {
        anyhow::ensure!(
            !name.is_empty() && name.chars().all(|c| c.is_ascii_alphanumeric() || "-_.".contains(c)),
            "--name {name:?}: expected letters, digits, '-', '_' or '.'"
        );
        let stamp = crate::clock::utc_now_rfc3339().replace([':', '-'], "");
        let mut path = runs_dir.join(format!("{stamp}-{name}"));
        let mut k = 1;
        while path.exists() {
            k += 1;
            path = runs_dir.join(format!("{stamp}-{name}-{k}"));
        }
        std::fs::create_dir_all(&path).with_context(|| format!("cannot create {}", path.display()))?;
        let lock = File::create(path.join(HOST_LOCK))
            .with_context(|| format!("cannot create {HOST_LOCK} in {}", path.display()))?;
        lock.lock()
            .with_context(|| format!("cannot lock {HOST_LOCK} in {}", path.display()))?;
        Ok(Self {
            path,
            _host: Some(std::sync::Arc::new(lock)),
        })
    }

    /// A file in it.
    pub fn file(&self, name: &str) -> PathBuf {
        self.path.join(name)
    }

    /// Writes a whole file (small, written once).
    pub fn write(&self, name: &str, text: &str) -> anyhow::Result<()> {
        let p = self.file(name);
        std::fs::write(&p, text).with_context(|| format!("cannot write {}", p.display()))
    }

    /// Writes a file atomically (a temporary then a rename), so a reader never sees half of it.
    pub fn replace(&self, name: &str, text: &str) -> anyhow::Result<()> {
        let tmp = self.file(&format!(".{name}.tmp"));
        std::fs::write(&tmp, text).with_context(|| format!("cannot write {}", tmp.display()))?;
        std::fs::rename(&tmp, self.file(name)).with_context(|| format!("cannot replace {name}"))
    }
}

/// SHA-256 of `bytes`, hex.
pub fn sha256_hex(bytes: &[u8]) -> String {
    Sha256::digest(bytes).iter().map(|b| format!("{b:02x}")).collect()
}

/// Everything the logger wrote, for the summary.
#[derive(Debug, Default)]
pub struct Logged {
    /// `(run time, telemetry)`.
    pub telemetry: Vec<(f64, Telemetry)>,
    /// Tracked frames.
    pub frames: Vec<CaptureRow>,
}

/// Runs the logger until every sender is gone (a blocking loop: run it on
/// its own thread). Flushes after each burst of messages.
pub fn logger(dir: &RunDir, mut rx: mpsc::Receiver<LogMsg>, truth: bool) -> anyhow::Result<Logged> {
    let mut tele = csv_rows::create::<TelemetryRow>(&dir.file("telemetry.csv"))?;
    let mut track = csv_rows::create::<TrackingRow>(&dir.file("tracking.csv"))?;
    let mut motion = csv_rows::create::<MotionRow>(&dir.file("motion.csv"))?;
    let mut truth_w = if truth {
        Some(csv_rows::create::<TruthRow>(&dir.file("truth.csv"))?)
    } else {
        None
    };
    let mut out = Logged::default();
    let mut batch = Vec::with_capacity(256);
    while rx.blocking_recv_many(&mut batch, 256) > 0 {
        for m in batch.drain(..) {
            match m {
                LogMsg::Telemetry(t, t_run, l1, shaft) => {
                    tele.serialize(TelemetryRow {
                        host_s: t.host_s,
                        mcu_clock: t.clock,
                        t_s: t_run,
                        reel_steps: t.position[Axis::Reel],
                        shaft_steps: t.position[Axis::MainShaft],
                        slider_steps: t.position[Axis::Slider],
                        l1_m: l1,
                        shaft_rad: shaft,
                        reel_queue: t.queue_depth[Axis::Reel],
                        shaft_queue: t.queue_depth[Axis::MainShaft],
                        faults: t.faults,
                        clamp_hold: u8::from(t.clamp_hold),
                    })?;
                    out.telemetry.push((t_run, t));
                }
                LogMsg::Frame(r) => {
                    track.serialize(live_tracking_row(&r))?;
                    if let (Some(w), Some(truth)) = (truth_w.as_mut(), r.truth) {
                        w.serialize(TruthRow::of(r.track.frame, r.track.t_s, &truth, true))?;
                    }
                    out.frames.push(r);
                }
                LogMsg::Motion(row) => motion.serialize(row)?,
            }
        }
        tele.flush()?;
        track.flush()?;
        motion.flush()?;
        if let Some(w) = truth_w.as_mut() {
            w.flush()?;
        }
    }
    Ok(out)
}

/// One live `tracking.csv` row: the replay's columns, the filtered ones left
/// empty (they need the whole series; the summary fills them in at the end).
fn live_tracking_row(r: &CaptureRow) -> TrackingRow {
    TrackingRow::from(&crate::vision::replay::Row {
        track: r.track,
        raw: r.raw,
        filtered: [None, None],
    })
}
