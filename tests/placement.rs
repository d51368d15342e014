//! Issue 13 section 1: placing the rig before a transit, on the simulated
//! rig. The slider is homed against its switch and moved to R, the reel is
//! homed (reel position 0 known) and the climber driven to the profile's
//! start; `run.toml` says how; the physics runs at the R the slider reached.

mod common;

use std::path::{Path, PathBuf};

use tetherlab::daemon::outcome::AbortReason;

/// The paper rig with a homed reel (switch at L1 = 0.03 m) and a slider
/// (20000 steps/m, switch at R = `home_r`, moved to R = `r`).
fn config(dir: &Path, r: f64, home_r: f64) -> PathBuf {
    let root = Path::new(env!("CARGO_MANIFEST_DIR")).join("calibration");
    let mut s = std::fs::read_to_string(root.join("paper-rig.toml")).expect("rig");
    s = s.replace("observe_orbits = 2.0", "observe_orbits = 0.5").replace(
        "calibration = \"paper-camera.toml\"",
        &format!(
            "calibration = {:?}",
            root.join("paper-camera.toml").display().to_string()
        ),
    );
    let i = s.find("[slider]").expect("slider section");
    let j = i + s[i + 1..].find("\n[").expect("next section") + 1;
    s.replace_range(
        i..j,
        &format!("[slider]\nenabled = true\nsteps_per_m = 20000.0\nr_m = {r}\nhome_switch_r_m = {home_r}\n"),
    );
    let k = s.find("[reel]").expect("reel section");
    let k = k + s[k + 1..].find("\n[").expect("next section") + 1;
    s.insert_str(k, "home_switch_l1_m = 0.03\n");
    let p = dir.join(format!("rig_{r}_{home_r}.toml"));
    std::fs::write(&p, s).expect("write");
    p
}

fn dry_run(dir: &Path, cfg: &Path, name: &str) -> (std::process::Output, Option<PathBuf>) {
    let profile = common::descent(dir, 3.6);
    let o = common::tetherlab(&[
        "dry-run",
        "--fast",
        "--config",
        cfg.to_str().expect("utf-8"),
        "--profile",
        profile.to_str().expect("utf-8"),
        "--runs-dir",
        dir.join("runs").to_str().expect("utf-8"),
        "--name",
        name,
    ]);
    // A run that ends in an error names its directory in the error.
    let text = format!(
        "{}\n{}",
        String::from_utf8_lossy(&o.stdout),
        String::from_utf8_lossy(&o.stderr)
    );
    let run = text
        .lines()
        .find_map(|l| l.split_once("run directory: ").map(|(_, d)| PathBuf::from(d.trim())));
    (o, run)
}

#[test]
fn the_slider_and_the_reel_are_homed_and_placed_before_the_transit() {
    let tmp = tempfile::tempdir().expect("tmp");
    let (o, dir) = dry_run(tmp.path(), &config(tmp.path(), 0.70, 0.60), "placed");
    let dir = dir.expect("run directory");
    let s: serde_json::Value =
        serde_json::from_str(&std::fs::read_to_string(dir.join("summary.json")).expect("summary")).expect("JSON");
    assert_eq!(
        s["status"],
        "completed",
        "{}\n{}",
        String::from_utf8_lossy(&o.stdout),
        String::from_utf8_lossy(&o.stderr)
    );
    let run: toml::Table = std::fs::read_to_string(dir.join("run.toml"))
        .expect("run.toml")
        .parse()
        .expect("TOML");
    let p = &run["placement"];
    assert_eq!(p["reel_zero"].as_str(), Some("homed"));
    assert_eq!(p["reel_zero_l1_m"].as_float(), Some(0.03));
    assert_eq!(p["slider"].as_str(), Some("homed"));
    // Telemetry: the reel 1 cm past its switch (the profile starts at 0.04 m), the slider 0.10 m past its own.
    let mut r = csv::Reader::from_path(dir.join("telemetry.csv")).expect("telemetry");
    let h = r.headers().expect("header").clone();
    let col = |n: &str| h.iter().position(|x| x == n).expect("column");
    let first = r.records().next().expect("a sample").expect("row");
    assert_eq!(&first[col("reel_steps")], "400");
    assert_eq!(&first[col("slider_steps")], "2000");
    assert_eq!(first[col("L1_m")].parse::<f64>().expect("L1"), 0.04);
    // The simulator's slider started 2 cm off R: its physics ran at the R
    // the slider reached, so the truth follows the rig model at R = 0.70 m
    // (2 cm off would be about 1 mrad RMS apart over this run).
    let rms = [0, 1].map(|j| s["truth"]["rms_truth_minus_model_rad"][j].as_f64().expect("rms"));
    assert!(rms.iter().all(|r| *r < 0.5e-3), "truth against the model: {rms:?} rad");
    let events = std::fs::read_to_string(dir.join("events.jsonl")).expect("events");
    for m in [
        "slider homed",
        "slider at R",
        "reel homed",
        "climber at the profile's start",
    ] {
        assert!(events.contains(m), "no `{m}` in events.jsonl");
    }
    eprintln!("placed: reel homed at L1 = 0.03 m, slider homed and at R = 0.70 m; truth vs model {rms:?} rad");
}

#[test]
fn a_slider_r_unlike_the_models_is_refused_and_a_missing_switch_aborts() {
    let tmp = tempfile::tempdir().expect("tmp");
    let (o, _) = dry_run(tmp.path(), &config(tmp.path(), 0.68, 0.60), "unlike");
    let err = String::from_utf8_lossy(&o.stderr);
    assert_eq!(o.status.code(), Some(3), "{err}");
    assert!(err.contains("slider.r_m") && err.contains("model"), "{err}");
    // A switch 0.67 m below where the slider starts: beyond the 0.5 m homing travel.
    let (o, dir) = dry_run(tmp.path(), &config(tmp.path(), 0.70, 0.05), "no-switch");
    let err = String::from_utf8_lossy(&o.stderr);
    assert!(!o.status.success(), "{err}");
    assert!(err.contains("no home switch"), "{err}");
    let dir = dir.expect("run directory");
    assert!(dir.join("run.toml").exists());
    let s: serde_json::Value =
        serde_json::from_str(&std::fs::read_to_string(dir.join("summary.json")).expect("summary")).expect("JSON");
    assert_eq!(s["status"], "aborted");
    let why: AbortReason = serde_json::from_value(s["abort"].clone()).expect("an abort reason");
    assert!(matches!(why, AbortReason::Placement { .. }), "{s}");
}

#[test]
fn ctrl_c_while_homing_halts_and_ends_the_run_before_the_table_turns() {
    let tmp = tempfile::tempdir().expect("tmp");
    let cfg = config(tmp.path(), 0.70, 0.60);
    let profile = common::descent(tmp.path(), 3.6);
    // Real time: the slider's homing takes about 6 s (0.12 m at 2 cm/s).
    let mut cmd = std::process::Command::new(env!("CARGO_BIN_EXE_tetherlab"));
    cmd.args(["dry-run", "--config", cfg.to_str().expect("utf-8")])
        .args(["--profile", profile.to_str().expect("utf-8")])
        .args(["--runs-dir", tmp.path().join("runs").to_str().expect("utf-8")])
        .args(["--name", "interrupted"])
        .stdout(std::process::Stdio::piped())
        .stderr(std::process::Stdio::piped());
    let mut child = common::logging_phases(&mut cmd).spawn().expect("spawn");
    let stderr = common::Stderr::of(&mut child);
    // Placing has started (phase Slider): the slider's homing runs for seconds.
    stderr.wait_for("phase=Slider", std::time::Duration::from_secs(30));
    let pid = child.id().to_string();
    assert!(std::process::Command::new("kill")
        .args(["-INT", &pid])
        .status()
        .expect("kill")
        .success());
    let o = child.wait_with_output().expect("wait");
    let err = stderr.all();
    assert!(!o.status.success(), "{err}");
    assert!(err.contains("while placing the rig"), "{err}");
    let runs = tmp.path().join("runs");
    let dir = std::fs::read_dir(&runs)
        .expect("runs")
        .next()
        .expect("a run")
        .expect("entry")
        .path();
    let s: serde_json::Value =
        serde_json::from_str(&std::fs::read_to_string(dir.join("summary.json")).expect("summary")).expect("JSON");
    assert_eq!(s["status"], "aborted", "{s}");
    // The table never turned: no main-shaft step in the telemetry.
    let tel = std::fs::read_to_string(dir.join("telemetry.csv")).unwrap_or_default();
    assert!(
        tel.lines().skip(1).all(|l| l.split(',').nth(4) == Some("0")),
        "the shaft moved"
    );
}
