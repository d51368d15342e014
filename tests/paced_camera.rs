//! Issue 23: a 5 MP, 60 fps camera tracked live beside the simulated rig's
//! link. The simulated camera cannot render 5 MP at 60 fps, so a fast
//! dry-run records it (`calibration/paper-rig-fixed-5mp.toml`, long enough to
//! cover a whole real-time run), and real-time dry-runs play that recording
//! as their camera (`--camera-recording`):
//! - on an idle PC: no frame shed, none missing, camera-to-estimate p99 at
//!   most two frame periods, and the link's figures (streaming jitter, the
//!   MCU's longest host silence) as a dry-run with the simulated camera has them;
//! - beside two busy loops (one per core): the run completes, and every frame
//!   shed is recorded in the gaps.
//!
//! About 2 minutes and a 450 MB recording, so left out of the README's test
//! command; CI runs it as a step of its own:
//! `cargo test --release --test paced_camera -- --ignored`.

mod common;

use common::{run_dir, summary};

use std::path::{Path, PathBuf};

/// `calibration/paper-rig-fixed-5mp.toml` observed for `orbits` after the transit.
fn config(dir: &Path, orbits: f64) -> PathBuf {
    let root = Path::new(env!("CARGO_MANIFEST_DIR")).join("calibration");
    let text = std::fs::read_to_string(root.join("paper-rig-fixed-5mp.toml")).expect("rig file");
    let cal = root.join("paper-camera-fixed-5mp.toml");
    let text = text
        .replace("observe_orbits = 2.0", &format!("observe_orbits = {orbits}"))
        .replace(
            "calibration = \"paper-camera-fixed-5mp.toml\"",
            &format!("calibration = {:?}", cal.display().to_string()),
        );
    assert!(text.contains(&format!("observe_orbits = {orbits}")));
    let p = dir.join(format!("rig-{orbits}.toml"));
    std::fs::write(&p, text).expect("write");
    p
}

fn dry_run(dir: &Path, cfg: &Path, profile: &Path, name: &str, extra: &[&str]) -> (PathBuf, serde_json::Value) {
    let o = common::dry_run_command(cfg, profile, &dir.join("runs"), name)
        .args(extra)
        .output()
        .expect("runs");
    let run = run_dir(&o);
    let s = summary(&run);
    assert_eq!(
        s["status"],
        "completed",
        "{name}: {}\n{}",
        s["reason"],
        String::from_utf8_lossy(&o.stderr)
    );
    (run, s)
}

fn f(v: &serde_json::Value) -> f64 {
    v.as_f64().unwrap_or_else(|| panic!("a number: {v}"))
}

/// The figures printed for the note: frames, shed, missing, found, latency, jitter, silence.
fn figures(name: &str, s: &serde_json::Value) -> String {
    let (c, t, l) = (&s["camera"], &s["timing"], &s["mcu_link"]);
    format!(
        "{name}: {} frames, {} shed, {} missing; found {:.1} / {:.1} %; camera-to-estimate p50 {:.1} / p99 {:.1} ms; \
         streaming jitter p99 {:.2} ms; the MCU's longest host silence {:.1} ms",
        c["frames"],
        c["frames_shed"],
        c["frames_missing"],
        f(&c["climber_found_pct"]),
        f(&c["sub_found_pct"]),
        f(&t["camera_to_estimate_ms"][0]),
        f(&t["camera_to_estimate_ms"][1]),
        f(&t["streaming_jitter_ms"][1]),
        f(&l["longest_host_silence_awake_ms"]),
    )
}

#[test]
#[ignore = "a 5 MP live camera, a CI step of its own: `cargo test --release --test paced_camera -- --ignored`"]
fn a_5_mp_60_fps_recording_is_tracked_live_and_sheds_only_on_a_busy_pc() {
    let tmp = tempfile::tempdir().expect("tmp");
    let dir = tmp.path();
    let profile = common::descent(dir, 3.6);
    // The recording: a longer observation than the live runs', so that it never plays again mid-run.
    let (rec, _) = dry_run(dir, &config(dir, 1.0), &profile, "recording", &["--fast"]);
    let video = rec.join("video.avi");
    let live_cfg = config(dir, 0.5);
    let camera = ["--camera-recording", video.to_str().expect("utf8")];

    // The link as it is with the simulated camera (640x480 via paper-rig.toml's own camera is not
    // comparable in load; the same rig with the simulated 5 MP camera cannot run live, so the
    // reference is the paper rig's real-time dry-run).
    let (_, reference) = dry_run(dir, &common::short_config(dir, 0.5), &profile, "reference", &[]);
    let (_, idle) = dry_run(dir, &live_cfg, &profile, "idle", &camera);
    eprintln!("{}", figures("simulated 640x480 camera", &reference));
    eprintln!("{}", figures("5 MP recording, idle PC", &idle));
    let c = &idle["camera"];
    assert_eq!(c["frames_shed"], 0, "{}", figures("idle", &idle));
    assert_eq!(c["frames_missing"], 0, "{}", figures("idle", &idle));
    assert!(
        f(&c["climber_found_pct"]) >= 99.0 && f(&c["sub_found_pct"]) >= 99.0,
        "{c}"
    );
    let period_ms = 1e3 / 60.0;
    assert!(
        f(&idle["timing"]["camera_to_estimate_ms"][1]) <= 2.0 * period_ms,
        "camera-to-estimate p99 over two frame periods: {}",
        figures("idle", &idle)
    );
    // The link's figures as with the simulated camera.
    let jitter = |s: &serde_json::Value| f(&s["timing"]["streaming_jitter_ms"][1]);
    let silence = |s: &serde_json::Value| f(&s["mcu_link"]["host_gap_ms"][1]);
    assert!(
        jitter(&idle) < jitter(&reference) + 2.0,
        "jitter p99 {} vs {}",
        jitter(&idle),
        jitter(&reference)
    );
    assert!(
        silence(&idle) < silence(&reference) + 5.0,
        "host silence p99 {} vs {}",
        silence(&idle),
        silence(&reference)
    );
    assert!(f(&idle["mcu_link"]["longest_host_silence_awake_ms"]) < 100.0);

    // Beside two busy loops: the camera side sheds, the gaps say where, the run completes.
    let busy = common::BusyLoops::start(2);
    let (_, loaded) = dry_run(dir, &live_cfg, &profile, "busy", &camera);
    drop(busy);
    eprintln!("{}", figures("5 MP recording, two busy loops", &loaded));
    let c = &loaded["camera"];
    let in_gaps: u64 = c["gaps"]
        .as_array()
        .expect("gaps")
        .iter()
        .map(|g| g[1].as_u64().expect("n"))
        .sum();
    assert_eq!(in_gaps, c["frames_missing"].as_u64().expect("missing"), "{c}");
    assert!(
        c["frames_shed"].as_u64().expect("shed") <= in_gaps,
        "every frame shed is in the gaps: {c}"
    );
    assert!(f(&loaded["mcu_link"]["longest_host_silence_awake_ms"]) < 100.0);
}
