//! The run directory `runs/<UTC>-<name>/` and the logger that fills it as the
//! run goes: every file is appended and flushed as data arrives, so a crash
//! or an abort leaves everything acquired so far readable.

use std::fs::File;
use std::io::{BufWriter, Write};
use std::path::{Path, PathBuf};

use anyhow::Context;
use firmware_protocol::message::Axis;
use sha2::{Digest, Sha256};
use tokio::sync::mpsc;

use super::csv_rows::{self, TelemetryRow, TruthRow};
use super::records::CaptureRow;
pub use super::records::LogMsg;
use crate::link::session::Telemetry;
use crate::vision::replay::TRACKING_HEADER;

/// A run's directory.
#[derive(Debug, Clone)]
pub struct RunDir {
    /// Its path.
    pub path: PathBuf,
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
        Ok(Self { path })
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
    let open = |name: &str, header: &str| -> anyhow::Result<BufWriter<File>> {
        let p = dir.file(name);
        let mut w = BufWriter::new(File::create(&p).with_context(|| format!("cannot create {}", p.display()))?);
        writeln!(w, "{header}")?;
        w.flush()?;
        Ok(w)
    };
    let mut tele = csv_rows::create::<TelemetryRow>(&dir.file("telemetry.csv"))?;
    let mut track = open("tracking.csv", TRACKING_HEADER)?;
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
                    write_track_row(&mut track, &r)?;
                    if let (Some(w), Some([l1_m, theta1_rad, theta2_rad])) = (truth_w.as_mut(), r.truth) {
                        w.serialize(TruthRow {
                            t_s: r.track.t_s,
                            l1_m,
                            theta1_rad,
                            theta2_rad,
                        })?;
                    }
                    out.frames.push(r);
                }
            }
        }
        tele.flush()?;
        track.flush()?;
        if let Some(w) = truth_w.as_mut() {
            w.flush()?;
        }
    }
    Ok(out)
}

/// One live `tracking.csv` row: the replay's columns, the filtered ones left
/// empty (they need the whole series; the summary fills them in at the end).
fn write_track_row(w: &mut impl Write, r: &CaptureRow) -> std::io::Result<()> {
    let row = crate::vision::replay::Row {
        track: r.track,
        raw: r.raw,
        filtered: [None, None],
    };
    crate::vision::replay::write_tracking_row(w, &row)
}
