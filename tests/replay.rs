//! `tetherlab replay` on a recording made by an independent generator
//! (OpenCV's camera model, `tests/data/gen_synthetic_video.py`), and its errors.

mod common;

use common::tetherlab;

use std::path::Path;

const DATA: &str = concat!(env!("CARGO_MANIFEST_DIR"), "/tests/data/cv_synthetic");

fn table(path: &Path) -> (Vec<String>, Vec<Vec<String>>) {
    let mut r = csv::Reader::from_path(path).expect("csv");
    let h = r.headers().expect("header").iter().map(str::to_owned).collect();
    (
        h,
        r.records()
            .map(|x| x.expect("row").iter().map(str::to_owned).collect())
            .collect(),
    )
}

#[test]
fn replay_of_an_independent_recording_is_accurate_and_honest() {
    let dir = tempfile::tempdir().expect("tempdir");
    let out = dir.path().to_str().expect("utf8");
    let run = tetherlab(&[
        "replay",
        &format!("{DATA}/video.avi"),
        "--calibration",
        &format!("{DATA}/calibration.toml"),
        "--cutoff-hz",
        "4",
        "--annotate",
        "--out",
        out,
    ]);
    assert!(run.status.success(), "{}", String::from_utf8_lossy(&run.stderr));
    let (h, rows) = table(&dir.path().join("tracking.csv"));
    assert_eq!(
        h.join(","),
        "t_s,frame,climber_found,climber_u_px,climber_v_px,climber_x_m,climber_y_m,sub_found,sub_u_px,sub_v_px,\
         sub_x_m,sub_y_m,theta1_raw_rad,theta2_raw_rad,theta1_rad,theta2_rad",
        "tracking.csv's documented columns"
    );
    let (th, truth) = table(&Path::new(DATA).join("truth.csv"));
    let col = |name: &str| h.iter().position(|x| x == name).expect("column");
    let tcol = |name: &str| th.iter().position(|x| x == name).expect("truth column");
    let (mut se, mut n) = (0.0, 0);
    for r in &rows {
        let frame: usize = r[col("frame")].parse().expect("frame");
        let t = &truth[frame];
        assert_eq!(
            t[tcol("recorded")],
            "1",
            "frame {frame} was dropped and must not appear"
        );
        if t[tcol("sub_visible")] == "0" {
            assert_eq!(
                r[col("sub_found")],
                "0",
                "frame {frame}: occluded subsatellite must be flagged"
            );
            assert!(
                r[col("sub_x_m")].is_empty() && r[col("theta2_raw_rad")].is_empty(),
                "frame {frame}: nothing invented"
            );
            continue;
        }
        assert_eq!(
            (r[col("climber_found")].as_str(), r[col("sub_found")].as_str()),
            ("1", "1"),
            "frame {frame}"
        );
        let (a1, a2): (f64, f64) = (
            r[col("theta1_raw_rad")].parse().expect("num"),
            r[col("theta2_raw_rad")].parse().expect("num"),
        );
        let (t1, t2): (f64, f64) = (
            t[tcol("theta1_rad")].parse().expect("num"),
            t[tcol("theta2_rad")].parse().expect("num"),
        );
        assert!(
            (a1 - t1).abs() < 0.02 && (a2 - t2).abs() < 0.02,
            "frame {frame}: identities swapped or lost? {a1} {a2} vs {t1} {t2}"
        );
        se += (a1 - t1).powi(2) + (a2 - t2).powi(2);
        n += 2;
    }
    let rms = (se / f64::from(n)).sqrt();
    assert!(rms <= 3e-3, "raw RMS error {rms:e} rad");
    let summary: serde_json::Value =
        serde_json::from_str(&std::fs::read_to_string(dir.path().join("summary.json")).expect("summary"))
            .expect("json");
    assert_eq!(summary["frames_read"], 35);
    assert_eq!(summary["frames_missing"], 1);
    assert_eq!(summary["frame_times_guessed"], false);
    assert_eq!(summary["frame_times"]["kind"], "file");
    // The same video without its frame times: they are guessed, and it says so.
    let alone = dir.path().join("alone");
    std::fs::create_dir_all(&alone).expect("dir");
    std::fs::copy(format!("{DATA}/video.avi"), alone.join("video.avi")).expect("copy");
    let guessed = tetherlab(&[
        "replay",
        alone.join("video.avi").to_str().expect("utf8"),
        "--calibration",
        &format!("{DATA}/calibration.toml"),
        "--out",
        alone.join("out").to_str().expect("utf8"),
    ]);
    assert!(guessed.status.success(), "{}", String::from_utf8_lossy(&guessed.stderr));
    assert!(String::from_utf8_lossy(&guessed.stderr).contains("guessed"));
    let s: serde_json::Value =
        serde_json::from_str(&std::fs::read_to_string(alone.join("out/summary.json")).expect("summary")).expect("json");
    assert_eq!(s["frame_times_guessed"], true);
    assert_eq!(s["frame_times"]["kind"], "guessed");
    assert!(std::fs::metadata(dir.path().join("angles.png")).expect("plot").len() > 10_000);
    assert!(
        std::fs::metadata(dir.path().join("annotated.avi"))
            .expect("annotated")
            .len()
            > 10_000
    );
    eprintln!(
        "independent recording: raw RMS {:.2} mrad over {} frames",
        rms * 1e3,
        n / 2
    );
}

#[test]
fn bad_inputs_name_the_file_or_key_and_write_nothing() {
    let dir = tempfile::tempdir().expect("tempdir");
    let out = dir.path().join("out");
    let o = out.to_str().expect("utf8");
    let cal = format!("{DATA}/calibration.toml");
    // Unreadable video.
    let missing = dir.path().join("nope.avi");
    let run = tetherlab(&[
        "replay",
        missing.to_str().expect("utf8"),
        "--calibration",
        &cal,
        "--out",
        o,
    ]);
    assert!(!run.status.success() && String::from_utf8_lossy(&run.stderr).contains("nope.avi"));
    // A calibration edited by `edit` must be refused with a message containing `want`.
    let bad_cal = dir.path().join("bad.toml");
    let refused = |edit: &dyn Fn(String) -> String, want: &[&str]| {
        std::fs::write(&bad_cal, edit(std::fs::read_to_string(&cal).expect("cal"))).expect("write");
        let video = format!("{DATA}/video.avi");
        let run = tetherlab(&[
            "replay",
            &video,
            "--calibration",
            bad_cal.to_str().expect("utf8"),
            "--out",
            o,
        ]);
        let err = String::from_utf8_lossy(&run.stderr);
        assert!(
            !run.status.success() && want.iter().all(|w| err.contains(w)),
            "expected {want:?} in: {err}"
        );
    };
    refused(&|t| t.replace("reel_m", "#reel_m"), &["bad.toml", "reel_m"]);
    refused(&|t| t.replace("width_px = 1280", "width_px = 640"), &["width_px"]);
    // A fixed camera's map turns with the table: one homography is refused.
    refused(
        &|t| t.replace("co-rotating", "fixed"),
        &["table.pixel_to_table", "fixed"],
    );
    assert!(
        !out.join("tracking.csv").exists(),
        "no partial output presented as complete"
    );
}

#[test]
fn calibrate_table_and_colors_write_the_calibration() {
    use opencv::prelude::*;
    let dir = tempfile::tempdir().expect("tempdir");
    let cal = dir.path().join("cal.toml");
    // As `calibrate intrinsics` leaves it (no [table] yet), with the operator's comment.
    std::fs::write(
        &cal,
        "# rig B, lens 8 mm, calibrated 2026-12-01\n[camera]\nmounting = \"co-rotating\"\nwidth_px = 1280\nheight_px = 1024\n",
    )
    .expect("write");
    // Correspondences from a known perspective homography.
    let h = [[2e-6, -6e-4, 0.76], [-6e-4, 1e-6, 0.38], [1e-5, -2e-5, 1.0]];
    let mut csv = String::from("u_px,v_px,x_m,y_m\n");
    for (u, v) in [
        (100.0, 100.0),
        (1200.0, 90.0),
        (1150.0, 950.0),
        (80.0, 900.0),
        (640.0, 512.0),
        (300.0, 700.0),
    ] {
        let w = h[2][0] * u + h[2][1] * v + h[2][2];
        csv.push_str(&format!(
            "{u},{v},{},{}\n",
            (h[0][0] * u + h[0][1] * v + h[0][2]) / w,
            (h[1][0] * u + h[1][1] * v + h[1][2]) / w
        ));
    }
    let points = dir.path().join("points.csv");
    std::fs::write(&points, csv).expect("write");
    let table = |extra: &[&str]| {
        let mut a = vec![
            "calibrate",
            "table",
            "--points",
            points.to_str().expect("utf8"),
            "--calibration",
            cal.to_str().expect("utf8"),
        ];
        a.extend_from_slice(extra);
        tetherlab(&a)
    };
    // Without the reel's position it says what to give, and writes nothing.
    let run = table(&[]);
    let err = String::from_utf8_lossy(&run.stderr);
    assert!(
        !run.status.success() && err.contains("--reel-m") && err.contains("cal.toml"),
        "{err}"
    );
    let run = table(&["--reel-m", "0.70,0.0"]);
    assert!(run.status.success(), "{}", String::from_utf8_lossy(&run.stderr));
    assert!(
        std::fs::read_to_string(&cal)
            .expect("cal")
            .starts_with("# rig B, lens 8 mm"),
        "the operator's comment is kept"
    );
    let out = String::from_utf8_lossy(&run.stdout);
    assert_eq!(out.matches("residual").count(), 6, "{out}");
    let loaded = tetherlab::vision::Calibration::load(&cal).expect("complete calibration now");
    let got = loaded.pixel_to_table(400.0, 300.0);
    let w = h[2][0] * 400.0 + h[2][1] * 300.0 + h[2][2];
    let want = [
        (h[0][0] * 400.0 + h[0][1] * 300.0 + h[0][2]) / w,
        (h[1][0] * 400.0 + h[1][1] * 300.0 + h[1][2]) / w,
    ];
    assert!((got[0] - want[0]).hypot(got[1] - want[1]) < 1e-6, "{got:?} vs {want:?}");

    let mut cap =
        opencv::videoio::VideoCapture::from_file(format!("{DATA}/video.avi").as_str(), opencv::videoio::CAP_ANY)
            .expect("video");
    let mut frame = opencv::core::Mat::default();
    assert!(cap.read(&mut frame).expect("read"));
    let png = dir.path().join("frame.png");
    opencv::imgcodecs::imwrite_def(png.display().to_string().as_str(), &frame).expect("png");
    let run = tetherlab(&[
        "calibrate",
        "colors",
        "--frame",
        png.to_str().expect("utf8"),
        "--calibration",
        cal.to_str().expect("utf8"),
    ]);
    assert!(run.status.success(), "{}", String::from_utf8_lossy(&run.stderr));
    let out = String::from_utf8_lossy(&run.stdout);
    // This recording has red distractors beside the two markers: the blobs
    // the ranges came from are listed, and the count is flagged.
    let blobs = out.matches("red blob").count();
    assert!(blobs >= 2, "the blobs the ranges came from: {out}");
    if blobs != 2 {
        assert!(String::from_utf8_lossy(&run.stderr).contains("the rig has 2 markers"));
    }
    assert!(
        std::fs::read_to_string(&cal).expect("cal").starts_with("# rig B"),
        "comment kept"
    );
    let loaded = tetherlab::vision::Calibration::load(&cal).expect("still valid");
    assert_eq!(loaded.markers.hsv_ranges.len(), 2);
    // A calibration for another image size is not written over with this frame's colours.
    let other = dir.path().join("other.toml");
    std::fs::write(&other, "[camera]\nwidth_px = 640\nheight_px = 480\n").expect("write");
    let run = tetherlab(&[
        "calibrate",
        "colors",
        "--frame",
        png.to_str().expect("utf8"),
        "--calibration",
        other.to_str().expect("utf8"),
    ]);
    let err = String::from_utf8_lossy(&run.stderr);
    assert!(!run.status.success() && err.contains("640x480"), "{err}");
    assert!(!std::fs::read_to_string(&other).expect("other").contains("hsv_ranges"));
    // The suggested ranges still find both markers of that frame.
    let mut det = tetherlab::vision::detect::Detector::new(&loaded.markers).expect("detector");
    assert!(det.detect(&frame, None).expect("detect").len() >= 2);
}
