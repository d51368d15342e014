//! Issue 13 section 1: a camera fixed above the turning, inclined table
//! (`calibration/paper-rig-fixed.toml`). A dry-run maps each frame with the
//! main shaft's telemetry; replaying the run directory does the same from its
//! telemetry.csv and reproduces its tracking.csv; replaying the bare video
//! finds the table angle from the fiducial. Each within 3 mrad RMS of the
//! simulator's truth.

mod common;

use std::path::{Path, PathBuf};

fn config(dir: &Path) -> PathBuf {
    let root = Path::new(env!("CARGO_MANIFEST_DIR")).join("calibration");
    let text = std::fs::read_to_string(root.join("paper-rig-fixed.toml")).expect("rig file");
    let cal = root.join("paper-camera-fixed.toml");
    let text = text.replace("observe_orbits = 2.0", "observe_orbits = 0.5").replace(
        "calibration = \"paper-camera-fixed.toml\"",
        &format!("calibration = {:?}", cal.display().to_string()),
    );
    let p = dir.join("rig.toml");
    std::fs::write(&p, text).expect("write");
    p
}

fn ok(o: &std::process::Output) -> String {
    let stdout = String::from_utf8_lossy(&o.stdout).to_string();
    assert!(o.status.success(), "{stdout}\n{}", String::from_utf8_lossy(&o.stderr));
    stdout
}

fn json(p: &Path) -> serde_json::Value {
    serde_json::from_str(&std::fs::read_to_string(p).expect("read")).expect("JSON")
}

/// RMS [rad] of tracking.csv's filtered th1, th2 against truth.csv (linear
/// between its samples), over the frames inside the truth's span.
fn rms_against_truth(tracking: &Path, truth: &Path) -> [f64; 2] {
    #[derive(serde::Deserialize)]
    struct Truth {
        t_s: f64,
        theta1_rad: f64,
        theta2_rad: f64,
    }
    let mut truth_rows: Vec<[f64; 3]> = Vec::new();
    for r in csv::Reader::from_path(truth).expect("truth").deserialize::<Truth>() {
        let r = r.expect("row");
        truth_rows.push([r.t_s, r.theta1_rad, r.theta2_rad]);
    }
    let mut sum = [0.0; 2];
    let mut n = [0usize; 2];
    let mut r = csv::Reader::from_path(tracking).expect("tracking");
    let h = r.headers().expect("header").clone();
    let col = |name: &str| h.iter().position(|x| x == name).expect("column");
    let (ct, c1, c2) = (col("t_s"), col("theta1_rad"), col("theta2_rad"));
    for rec in r.records() {
        let rec = rec.expect("row");
        let t: f64 = rec[ct].parse().expect("t");
        let k = truth_rows.partition_point(|s| s[0] <= t);
        if k == 0 || k >= truth_rows.len() {
            continue;
        }
        let (a, b) = (truth_rows[k - 1], truth_rows[k]);
        let f = (t - a[0]) / (b[0] - a[0]);
        for (j, c) in [c1, c2].into_iter().enumerate() {
            if let Ok(v) = rec[c].parse::<f64>() {
                let truth = a[j + 1] + f * (b[j + 1] - a[j + 1]);
                sum[j] += (v - truth).powi(2);
                n[j] += 1;
            }
        }
    }
    assert!(n[0] > 100 && n[1] > 100, "only {n:?} frames compared");
    [(sum[0] / n[0] as f64).sqrt(), (sum[1] / n[1] as f64).sqrt()]
}

#[test]
fn a_fixed_camera_dry_run_and_its_replays_meet_3_mrad_against_truth() {
    let tmp = tempfile::tempdir().expect("tmp");
    let cfg = config(tmp.path());
    let profile = common::descent(tmp.path(), 3.6);
    let runs = tmp.path().join("runs");
    let out = ok(&common::tetherlab(&[
        "dry-run",
        "--fast",
        "--config",
        cfg.to_str().expect("utf-8"),
        "--profile",
        profile.to_str().expect("utf-8"),
        "--runs-dir",
        runs.to_str().expect("utf-8"),
        "--name",
        "fixed",
    ]));
    let dir = PathBuf::from(
        out.lines()
            .find_map(|l| l.strip_prefix("run directory: "))
            .expect("run directory"),
    );
    let s = json(&dir.join("summary.json"));
    assert_eq!(s["status"], "completed", "{out}");
    let live = [0, 1].map(|j| s["truth"]["rms_filtered_rad"][j].as_f64().expect("rms"));
    assert!(live.iter().all(|r| *r <= 3e-3), "live, from telemetry: {live:?} rad");

    // The run directory: the table angle from its telemetry.csv, the same tracking.
    let again = tmp.path().join("again");
    ok(&common::tetherlab(&[
        "replay",
        dir.to_str().expect("utf-8"),
        "--out",
        again.to_str().expect("utf-8"),
    ]));
    assert_eq!(json(&again.join("summary.json"))["table_angle"], "telemetry");
    assert!(
        std::fs::read(dir.join("tracking.csv")).expect("run")
            == std::fs::read(again.join("tracking.csv")).expect("replay"),
        "the replay of the run directory differs from its tracking.csv"
    );

    // The bare recording: the table angle from the fiducial.
    let bare = tmp.path().join("bare");
    let cal = Path::new(env!("CARGO_MANIFEST_DIR")).join("calibration/paper-camera-fixed.toml");
    ok(&common::tetherlab(&[
        "replay",
        dir.join("video.avi").to_str().expect("utf-8"),
        "--calibration",
        cal.to_str().expect("utf-8"),
        "--timestamps",
        dir.join("frame_times.csv").to_str().expect("utf-8"),
        "--out",
        bare.to_str().expect("utf-8"),
    ]));
    let b = json(&bare.join("summary.json"));
    assert_eq!(b["table_angle"], "fiducial");
    assert!(b["climber_found_pct"].as_f64().expect("found") > 99.0, "{b}");
    let fid = rms_against_truth(&bare.join("tracking.csv"), &dir.join("truth.csv"));
    assert!(fid.iter().all(|r| *r <= 3e-3), "replay by the fiducial: {fid:?} rad");

    // Without telemetry or a fiducial, a fixed camera cannot be replayed: said so.
    let text = std::fs::read_to_string(&cal).expect("cal");
    let blind = tmp.path().join("blind.toml");
    let cut =
        text.split("\n[fixed.fiducial]\n").next().expect("head").to_string() + "\n[markers]\narea_px = [10, 20000]\n";
    std::fs::write(&blind, cut).expect("write");
    let o = common::tetherlab(&[
        "replay",
        dir.join("video.avi").to_str().expect("utf-8"),
        "--calibration",
        blind.to_str().expect("utf-8"),
        "--out",
        tmp.path().join("no").to_str().expect("utf-8"),
    ]);
    let err = String::from_utf8_lossy(&o.stderr);
    assert!(
        !o.status.success() && err.contains("table angle") && err.contains("fiducial"),
        "{err}"
    );
    eprintln!(
        "fixed camera vs truth, RMS th1/th2: live {:.2}/{:.2} mrad; replay by the fiducial {:.2}/{:.2} mrad",
        live[0] * 1e3,
        live[1] * 1e3,
        fid[0] * 1e3,
        fid[1] * 1e3
    );
}
