//! What `tetherlab serve RUNS_DIR` shows: the run and campaign directories
//! under a root, read from their files as they are (nothing is written),
//! and each run's recording frame by frame with its tracked markers.

use std::collections::HashMap;
use std::path::{Component, Path, PathBuf};

use serde::Serialize;
use serde_json::Value;

use crate::vision::avi::MjpegAvi;

/// How deep under the root directories are looked for (`reproduce`'s
/// output holds its runs in `runs/`).
const MAX_DEPTH: usize = 3;

/// The files a page may fetch from a run or campaign directory, by extension.
const SERVED: &[&str] = &["png", "json", "jsonl", "csv", "md", "toml", "log", "txt"];

/// One run directory, as the list shows it.
#[derive(Debug, Clone, Serialize)]
pub struct RunEntry {
    /// Its path under the root, `/`-separated: the run's id on the page.
    pub id: String,
    /// The name given at the start (the directory's name after its time).
    pub name: String,
    /// When it started (UTC, from the directory's name), or its summary's age.
    pub date_utc: String,
    /// `run` or `dry-run`.
    pub kind: String,
    /// `completed`, `stopped`, `aborted`, `running`, or `interrupted` (its
    /// host died: `running` with nobody holding its lock).
    pub status: String,
    /// Why it did not complete, in words.
    pub reason: Option<String>,
    /// Filtered θ1, θ2 at tf [rad].
    pub theta_tf_rad: [Option<f64>; 2],
    /// Residual libration amplitude after tf [rad].
    pub residual_amplitude_rad: [Option<f64>; 2],
    /// Its figures (`*.png`).
    pub figures: Vec<String>,
    /// Whether it has a recording (`video.avi`).
    pub video: bool,
}

/// One campaign directory (`campaign.csv` and its table and figure).
#[derive(Debug, Clone, Serialize)]
pub struct CampaignEntry {
    /// Its path under the root, `/`-separated.
    pub id: String,
    /// `campaign.md`: the table.
    pub table_md: String,
    /// Its figures (`*.png`).
    pub figures: Vec<String>,
}

/// Everything under the root.
#[derive(Debug, Clone, Default, Serialize)]
pub struct Catalogue {
    /// Runs, newest first.
    pub runs: Vec<RunEntry>,
    /// Campaigns, by path.
    pub campaigns: Vec<CampaignEntry>,
}

/// A request the catalogue cannot answer.
#[derive(Debug, thiserror::Error)]
pub enum BrowseError {
    /// No run or campaign by that id, or a path that leaves the root.
    #[error("no run or campaign {0:?} under the served directory")]
    NoSuchDir(String),
    /// A file that is not served, or not there.
    #[error("{dir}: no file {name:?} to serve (only a run's own .png, .json, .jsonl, .csv, .md, .toml, .log files)")]
    NoSuchFile {
        /// The directory's id.
        dir: String,
        /// The name asked for.
        name: String,
    },
    /// Reading the recording failed.
    #[error("{0}")]
    Video(String),
}

/// A recorded frame as the page shows it.
#[derive(Debug, Clone)]
pub struct RecordedFrame {
    /// The JPEG as recorded.
    pub jpeg: Vec<u8>,
    /// Its camera frame number and run time [s] (`frame_times.csv`).
    pub frame: Option<(u64, f64)>,
    /// The markers tracked on it, climber then subsatellite (`tracking.csv`).
    pub markers: [Option<[f64; 2]>; 2],
    /// Frames in the recording (as far as `frame_times.csv` goes).
    pub frames: usize,
}

/// Reads the catalogue of `root` (runs and campaigns up to [`MAX_DEPTH`] deep).
pub fn scan(root: &Path) -> Catalogue {
    let mut c = Catalogue::default();
    walk(root, root, 0, &mut c);
    c.runs.sort_by(|a, b| b.date_utc.cmp(&a.date_utc).then(a.id.cmp(&b.id)));
    c.campaigns.sort_by(|a, b| a.id.cmp(&b.id));
    c
}

/// The directory `id` names under `root`, if it is a run's or a campaign's.
pub fn dir_of(root: &Path, id: &str) -> Result<PathBuf, BrowseError> {
    let rel = Path::new(id);
    let plain = rel.components().all(|c| matches!(c, Component::Normal(_)));
    let dir = root.join(rel);
    if plain && (dir.join("summary.json").is_file() || dir.join("campaign.csv").is_file()) {
        Ok(dir)
    } else {
        Err(BrowseError::NoSuchDir(id.to_string()))
    }
}

/// The file `name` of the directory `id`: only its own files of the kinds in [`SERVED`].
pub fn file_of(root: &Path, id: &str, name: &str) -> Result<PathBuf, BrowseError> {
    let dir = dir_of(root, id)?;
    let refused = || BrowseError::NoSuchFile {
        dir: id.to_string(),
        name: name.to_string(),
    };
    let ext = Path::new(name).extension().and_then(|e| e.to_str()).unwrap_or("");
    let plain = !name.contains(['/', '\\']) && !name.starts_with('.');
    let path = dir.join(name);
    if plain && SERVED.contains(&ext) && path.is_file() {
        Ok(path)
    } else {
        Err(refused())
    }
}

/// Frame `k` (from 0, in recording order) of run `id`'s `video.avi`, with its markers.
pub fn frame(root: &Path, id: &str, k: usize) -> Result<RecordedFrame, BrowseError> {
    let dir = dir_of(root, id)?;
    let times = read_frame_times(&dir.join("frame_times.csv"));
    let mut avi = MjpegAvi::open(&dir.join("video.avi")).map_err(|e| BrowseError::Video(e.to_string()))?;
    let mut jpeg = None;
    for _ in 0..=k {
        jpeg = avi.next_jpeg().map_err(|e| BrowseError::Video(e.to_string()))?;
        if jpeg.is_none() {
            break;
        }
    }
    let jpeg = jpeg.ok_or_else(|| BrowseError::Video(format!("{id}: the recording has no frame {k}")))?;
    let frame = times.get(k).copied();
    let markers = frame
        .and_then(|(n, _)| read_markers(&dir.join("tracking.csv")).remove(&n))
        .unwrap_or([None, None]);
    Ok(RecordedFrame {
        jpeg,
        frame,
        markers,
        frames: times.len(),
    })
}

fn walk(root: &Path, dir: &Path, depth: usize, c: &mut Catalogue) {
    if dir.join("summary.json").is_file() {
        if let Some(r) = run_entry(root, dir) {
            c.runs.push(r);
        }
        return;
    }
    if dir.join("campaign.csv").is_file() {
        c.campaigns.push(CampaignEntry {
            id: id_of(root, dir),
            table_md: std::fs::read_to_string(dir.join("campaign.md")).unwrap_or_default(),
            figures: files_with(dir, "png"),
        });
    }
    if depth >= MAX_DEPTH {
        return;
    }
    let Ok(entries) = std::fs::read_dir(dir) else { return };
    for e in entries.flatten() {
        if e.file_type().is_ok_and(|t| t.is_dir()) {
            walk(root, &e.path(), depth + 1, c);
        }
    }
}

fn run_entry(root: &Path, dir: &Path) -> Option<RunEntry> {
    let s: Value = serde_json::from_str(&std::fs::read_to_string(dir.join("summary.json")).ok()?).ok()?;
    let base = dir.file_name()?.to_string_lossy().into_owned();
    let (date_utc, name) = split_name(&base).unwrap_or_else(|| (modified_utc(dir), base.clone()));
    let mut status = s["status"].as_str().unwrap_or("unknown").to_string();
    let mut reason = s["reason"].as_str().map(str::to_string);
    if let Some(i) = crate::daemon::rundir::interrupted(dir) {
        status = "interrupted".into();
        reason = Some(i.to_string());
    }
    let pair = |v: &Value| [v[0].as_f64(), v[1].as_f64()];
    Some(RunEntry {
        id: id_of(root, dir),
        name,
        date_utc,
        kind: s["kind"].as_str().unwrap_or("").to_string(),
        status,
        reason,
        theta_tf_rad: pair(&s["theta_tf_rad"]),
        residual_amplitude_rad: pair(&s["residual_amplitude_rad"]),
        figures: files_with(dir, "png"),
        video: dir.join("video.avi").is_file(),
    })
}

/// `20261224T165412Z-name` → (`2026-12-24 16:54:12`, `name`).
fn split_name(base: &str) -> Option<(String, String)> {
    let (t, name) = base.split_once('-')?;
    let ok = t.len() == 16 && t.as_bytes()[8] == b'T' && t.ends_with('Z');
    ok.then(|| {
        let d = |a: usize, b: usize| &t[a..b];
        (
            format!(
                "{}-{}-{} {}:{}:{}",
                d(0, 4),
                d(4, 6),
                d(6, 8),
                d(9, 11),
                d(11, 13),
                d(13, 15)
            ),
            name.to_string(),
        )
    })
}

fn modified_utc(dir: &Path) -> String {
    std::fs::metadata(dir.join("summary.json"))
        .and_then(|m| m.modified())
        .map(|t| {
            humantime::format_rfc3339_seconds(t)
                .to_string()
                .replace('T', " ")
                .replace('Z', "")
        })
        .unwrap_or_default()
}

fn id_of(root: &Path, dir: &Path) -> String {
    let rel = dir.strip_prefix(root).unwrap_or(dir);
    let parts: Vec<String> = rel
        .components()
        .map(|c| c.as_os_str().to_string_lossy().into_owned())
        .collect();
    parts.join("/")
}

fn files_with(dir: &Path, ext: &str) -> Vec<String> {
    let mut v: Vec<String> = std::fs::read_dir(dir)
        .into_iter()
        .flatten()
        .flatten()
        .filter_map(|e| e.file_name().into_string().ok())
        .filter(|n| Path::new(n).extension().is_some_and(|e| e == ext))
        .collect();
    v.sort();
    v
}

/// `frame_times.csv`: `(frame, t_s)` in recording order.
fn read_frame_times(path: &Path) -> Vec<(u64, f64)> {
    let Ok(mut r) = csv::Reader::from_path(path) else {
        return Vec::new();
    };
    r.records()
        .flatten()
        .filter_map(|rec| Some((rec.get(0)?.parse().ok()?, rec.get(1)?.parse().ok()?)))
        .collect()
}

/// `tracking.csv`'s marker pixels by frame number (`None` where not found).
fn read_markers(path: &Path) -> HashMap<u64, [Option<[f64; 2]>; 2]> {
    let Ok(mut r) = csv::Reader::from_path(path) else {
        return HashMap::new();
    };
    let Ok(h) = r.headers().cloned() else {
        return HashMap::new();
    };
    let col = |name: &str| h.iter().position(|c| c == name);
    let cols = [
        "frame",
        "climber_found",
        "climber_u_px",
        "climber_v_px",
        "sub_found",
        "sub_u_px",
        "sub_v_px",
    ]
    .map(col);
    let Some(cols) = cols.into_iter().collect::<Option<Vec<usize>>>() else {
        return HashMap::new();
    };
    let mut out = HashMap::new();
    for rec in r.records().flatten() {
        let f = |i: usize| rec.get(cols[i]).and_then(|v| v.parse::<f64>().ok());
        let marker = |found: usize| {
            (f(found) == Some(1.0))
                .then(|| Some([f(found + 1)?, f(found + 2)?]))
                .flatten()
        };
        if let Some(n) = f(0) {
            out.insert(n as u64, [marker(1), marker(4)]);
        }
    }
    out
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn a_run_directory_s_name_gives_its_date_and_name() {
        assert_eq!(
            split_name("20261224T165412Z-busy-3"),
            Some(("2026-12-24 16:54:12".into(), "busy-3".into()))
        );
        assert_eq!(split_name("smoke"), None);
        assert_eq!(split_name("2026-12-24"), None);
    }

    #[test]
    fn only_a_run_s_own_files_are_served() {
        let tmp = tempfile::tempdir().expect("tmp");
        let run = tmp.path().join("20261224T165412Z-a");
        std::fs::create_dir(&run).expect("dir");
        std::fs::write(run.join("summary.json"), r#"{"status":"completed","kind":"dry-run"}"#).expect("write");
        std::fs::write(run.join("angles.png"), b"png").expect("write");
        std::fs::write(tmp.path().join("secret.json"), b"{}").expect("write");
        let root = tmp.path();
        let id = "20261224T165412Z-a";
        assert!(file_of(root, id, "angles.png").is_ok());
        assert!(file_of(root, id, "summary.json").is_ok());
        for bad in [
            "../secret.json",
            "/etc/passwd",
            ".hidden.json",
            "video.avi",
            "missing.png",
        ] {
            assert!(file_of(root, id, bad).is_err(), "{bad}");
        }
        for bad in ["..", "../..", "/tmp", "20261224T165412Z-a/.."] {
            assert!(dir_of(root, bad).is_err(), "{bad}");
        }
        // A run whose host died: `running`, and nobody holds its lock.
        let dead = tmp.path().join("20261224T170000Z-b");
        std::fs::create_dir(&dead).expect("dir");
        std::fs::write(dead.join("summary.json"), r#"{"status":"running","kind":"run"}"#).expect("write");
        let c = scan(root);
        let names: Vec<&str> = c.runs.iter().map(|r| r.name.as_str()).collect();
        assert_eq!(names, ["b", "a"], "newest first");
        assert_eq!(c.runs[0].status, "interrupted");
        assert!(c.runs[0].reason.as_deref().is_some_and(|r| r.contains("host died")));
        assert_eq!(c.runs[1].status, "completed");
        assert_eq!(c.runs[1].figures, ["angles.png"]);
    }
}
