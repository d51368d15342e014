//! The daemon end to end on the simulated rig: `tetherlab dry-run` and
//! `tetherlab reproduce --rig sim` as processes, with `tetherlab-sim` on a
//! real pty and its camera on a Unix socket. Needs `cargo test --workspace --release`
//! (which builds tetherlab-sim beside tetherlab). The runs take the machine's
//! cores, so they run one at a time.

mod common;

use std::path::{Path, PathBuf};
use std::process::{Command, Output};
use std::sync::Mutex;
use std::time::Duration;

use tetherlab::daemon::outcome::AbortReason;
use tetherlab::sim_child::SimChild;
use tetherlab::sim_options::SimOptions;

use common::{descent, run_dir, short_config, summary, tetherlab};

static ONE_AT_A_TIME: Mutex<()> = Mutex::new(());

fn serial() -> std::sync::MutexGuard<'static, ()> {
    let sim = Path::new(env!("CARGO_BIN_EXE_tetherlab")).with_file_name("tetherlab-sim");
    assert!(
        sim.is_file(),
        "{} is missing: run the tests with `cargo test --workspace --release`",
        sim.display()
    );
    ONE_AT_A_TIME.lock().unwrap_or_else(|e| e.into_inner())
}

fn repo(p: &str) -> PathBuf {
    Path::new(env!("CARGO_MANIFEST_DIR")).join(p)
}

/// Every file a completed dry-run leaves in its run directory.
const DRY_RUN_FILES: [&str; 11] = [
    "run.toml",
    "calibration.toml",
    "profile.csv",
    "commanded.csv",
    "telemetry.csv",
    "video.avi",
    "frame_times.csv",
    "tracking.csv",
    "events.jsonl",
    "truth.csv",
    "angles.png",
];

/// The dry-run acceptance on a run's summary: completed; camera against truth
/// at most 5 mrad RMS, filtered and raw; the reel within one step of the plan;
/// the clamp release, as the MCU reported it, within 1 ms of its schedule.
/// Returns the reel error [steps] and the release error [ms].
fn assert_dry_run_acceptance(name: &str, s: &serde_json::Value) -> (f64, f64) {
    assert_eq!(s["status"], "completed", "{name}: {}", s["reason"]);
    for j in 0..2 {
        let filtered = f(&s["truth"]["rms_filtered_rad"][j]);
        let raw = f(&s["truth"]["rms_raw_rad"][j]);
        assert!(
            filtered <= 5e-3 && raw <= 5e-3,
            "{name}: th{} {filtered} / {raw} rad RMS",
            j + 1
        );
    }
    let reel = f(&s["reel"]["max_error_steps"]);
    assert!(reel <= 1.0, "{name}: reel off the plan by {reel} steps");
    let release_ms = f(&s["timing"]["release_error_ms"]);
    assert!(
        release_ms.abs() <= 1.0,
        "{name}: clamp released {release_ms} ms from its schedule"
    );
    (reel, release_ms)
}

fn f(v: &serde_json::Value) -> f64 {
    v.as_f64().unwrap_or_else(|| panic!("not a number: {v}"))
}

/// `dry-run` arguments for a constant-speed 3.6 s descent on the paper rig
/// observed for `observe_orbits`, into `<tmp>/runs`, then `extra`.
fn dry_run_args(tmp: &Path, observe_orbits: f64, extra: &[&str]) -> Vec<String> {
    let cfg = short_config(tmp, observe_orbits);
    args_for(&cfg, &descent(tmp, 3.6), &tmp.join("runs"), extra)
}

/// `dry-run --config cfg --profile profile --runs-dir runs`, then `extra`.
fn args_for(cfg: &Path, profile: &Path, runs: &Path, extra: &[&str]) -> Vec<String> {
    let mut v: Vec<String> = ["dry-run", "--config"].map(String::from).to_vec();
    v.push(cfg.display().to_string());
    v.push("--profile".into());
    v.push(profile.display().to_string());
    v.push("--runs-dir".into());
    v.push(runs.display().to_string());
    v.extend(extra.iter().map(|s| s.to_string()));
    v
}

/// Runs `tetherlab` with owned arguments.
fn tetherlab_owned(args: &[String]) -> Output {
    tetherlab(&args.iter().map(String::as_str).collect::<Vec<_>>())
}

/// A dry-run's `truth.csv` has the one truth layout, and its markers are
/// where its state puts them: the climber L1 from the reel's axis at th1, the
/// subsatellite from the climber along th2 (physics.md section 1).
fn truth_is_consistent(p: &Path) {
    #[derive(serde::Deserialize)]
    #[allow(non_snake_case)]
    struct Truth {
        L1_m: f64,
        theta1_rad: f64,
        theta2_rad: f64,
        climber_x_m: f64,
        climber_y_m: f64,
        sub_x_m: f64,
        sub_y_m: f64,
        recorded: u8,
    }
    if !p.exists() {
        return;
    }
    let mut r = csv::Reader::from_path(p).expect("truth.csv");
    let header: Vec<String> = r.headers().expect("header").iter().map(str::to_owned).collect();
    assert_eq!(
        header.join(","),
        "frame,t_s,L1_m,theta1_rad,theta2_rad,climber_x_m,climber_y_m,sub_x_m,sub_y_m,climber_visible,sub_visible,recorded"
    );
    for t in r.deserialize::<Truth>() {
        let t = t.expect("truth row");
        assert_eq!(t.recorded, 1, "the daemon logs frames it received");
        assert!(
            (t.climber_y_m + t.L1_m * t.theta1_rad.sin()).abs() < 1e-9,
            "climber off its tether: {} m",
            t.climber_y_m
        );
        let (dx, dy) = (t.climber_x_m - t.sub_x_m, t.climber_y_m - t.sub_y_m);
        assert!(
            (dy.atan2(dx) - t.theta2_rad).abs() < 1e-9,
            "subsatellite off tether 2: {} rad against {}",
            dy.atan2(dx),
            t.theta2_rad
        );
    }
}

/// Every CSV in `dir` parses with a constant number of fields.
fn csvs_readable(dir: &Path) {
    for name in [
        "commanded.csv",
        "telemetry.csv",
        "tracking.csv",
        "frame_times.csv",
        "truth.csv",
    ] {
        let p = dir.join(name);
        if name == "truth.csv" && !p.exists() {
            continue;
        }
        let mut r = csv::Reader::from_path(&p).unwrap_or_else(|e| panic!("{}: {e}", p.display()));
        let n = r.headers().expect("header").len();
        for rec in r.records() {
            let rec = rec.unwrap_or_else(|e| panic!("{}: {e}", p.display()));
            assert_eq!(rec.len(), n, "{}", p.display());
        }
    }
    truth_is_consistent(&dir.join("truth.csv"));
    for line in std::fs::read_to_string(dir.join("events.jsonl"))
        .expect("events")
        .lines()
    {
        serde_json::from_str::<serde_json::Value>(line).expect("each event is JSON");
    }
    toml::from_str::<toml::Value>(&std::fs::read_to_string(dir.join("run.toml")).expect("run.toml")).expect("TOML");
}

/// `(frame, th1 raw, th2 raw)` of a tracking.csv.
fn raw_angles(p: &Path) -> Vec<(u64, Option<f64>, Option<f64>)> {
    let mut r = csv::Reader::from_path(p).expect("tracking.csv");
    let h = r.headers().expect("header").clone();
    let col = |n: &str| h.iter().position(|x| x == n).expect(n);
    let (fr, a, b) = (col("frame"), col("theta1_raw_rad"), col("theta2_raw_rad"));
    r.records()
        .map(|rec| {
            let rec = rec.expect("row");
            let num = |i: usize| rec.get(i).and_then(|v| v.parse::<f64>().ok());
            (rec[fr].parse().expect("frame"), num(a), num(b))
        })
        .collect()
}

/// Replays the run directory (`tetherlab replay RUN_DIR`: its video, frame
/// times, calibration, tether and filter) and returns the first line of its
/// tracking.csv that differs from the live one, if any.
fn replay_difference(dir: &Path, out: &Path) -> Option<String> {
    let o = tetherlab(&[
        "replay",
        dir.to_str().expect("utf8"),
        "--out",
        out.to_str().expect("utf8"),
    ]);
    assert!(o.status.success(), "{}", String::from_utf8_lossy(&o.stderr));
    let summary: serde_json::Value =
        serde_json::from_str(&std::fs::read_to_string(out.join("summary.json")).expect("summary")).expect("JSON");
    assert_eq!(
        summary["frame_times_guessed"], false,
        "a run's frame times are measured"
    );
    let live = std::fs::read_to_string(dir.join("tracking.csv")).expect("live tracking.csv");
    let replayed = std::fs::read_to_string(out.join("tracking.csv")).expect("replayed tracking.csv");
    let first = live
        .lines()
        .zip(replayed.lines())
        .enumerate()
        .find(|(_, (a, b))| a != b);
    match first {
        Some((k, (a, b))) => Some(format!("line {}: live `{a}`, replay `{b}`", k + 1)),
        None if live.lines().count() != replayed.lines().count() => Some("a different number of rows".into()),
        None => None,
    }
}

#[test]
fn every_paper_profile_completes_a_dry_run_and_its_recording_replays_exactly() {
    let _one = serial();
    let tmp = tempfile::tempdir().expect("tmp");
    let out = tmp.path().join("reproduce");
    let o = tetherlab(&["reproduce", "--rig", "sim", "--out", out.to_str().expect("utf8")]);
    assert!(o.status.success(), "{}", String::from_utf8_lossy(&o.stderr));
    let table = std::fs::read_to_string(out.join("table1_rig.md")).expect("table");
    assert_eq!(
        table
            .lines()
            .filter(|l| l.starts_with("| descent") || l.starts_with("| ascent"))
            .count(),
        12
    );
    let mut runs: Vec<PathBuf> = std::fs::read_dir(out.join("runs"))
        .expect("runs")
        .map(|e| e.expect("entry").path())
        .collect();
    runs.sort();
    assert_eq!(runs.len(), 12, "{runs:?}");
    for (k, dir) in runs.iter().enumerate() {
        let s = summary(dir);
        let name = dir.display();
        let (reel, release_ms) = assert_dry_run_acceptance(&name.to_string(), &s);
        assert!(f(&s["reel"]["samples"]) > 500.0, "{name}: telemetry all along");
        for file in DRY_RUN_FILES {
            assert!(dir.join(file).is_file(), "{name}: no {file}");
        }
        csvs_readable(dir);
        let events = std::fs::read_to_string(dir.join("events.jsonl")).expect("events");
        for phase in ["Connect", "SpinUp", "Release", "Transit", "Observe", "Stop", "Finished"] {
            assert!(
                events.contains(&format!("\"phase\":\"{phase}\"")),
                "{name}: no {phase} in events"
            );
        }
        // The simulated rig follows the rig model the plans are made on.
        let fidelity = [0, 1].map(|j| f(&s["truth"]["rms_truth_minus_model_rad"][j]));
        // The target, on every paper profile.
        let bound = 0.5e-3;
        assert!(
            fidelity.iter().all(|&e| e <= bound),
            "{name}: truth departs from the rig model by {fidelity:?} rad RMS (bound {bound})"
        );
        let diff = replay_difference(dir, &tmp.path().join(format!("replay{k}")));
        assert!(diff.is_none(), "{name}: its replay's tracking.csv differs: {diff:?}");
        eprintln!(
            "{}: {:.2}x real time, camera-truth {:.2}/{:.2} mrad, truth-model {:.2}/{:.2} mrad, reel {reel:.2} steps, release {release_ms:+.3} ms",
            dir.file_name().and_then(|n| n.to_str()).unwrap_or(""),
            f(&s["timing"]["speedup"]),
            1e3 * f(&s["truth"]["rms_filtered_rad"][0]),
            1e3 * f(&s["truth"]["rms_filtered_rad"][1]),
            1e3 * fidelity[0],
            1e3 * fidelity[1],
        );
    }
}

#[test]
fn one_percent_corruption_completes_unaffected_and_a_real_time_run_reports_its_timing() {
    let _one = serial();
    let tmp = tempfile::tempdir().expect("tmp");
    let o = tetherlab_owned(&dry_run_args(tmp.path(), 0.5, &["--sim-corrupt-rate", "0.01"]));
    assert!(o.status.success(), "{}", String::from_utf8_lossy(&o.stderr));
    let dir = run_dir(&o);
    let s = summary(&dir);
    assert_eq!(s["status"], "completed");
    assert!(f(&s["reel"]["max_error_steps"]) <= 1.0);
    for j in 0..2 {
        assert!(f(&s["truth"]["rms_filtered_rad"][j]) <= 5e-3);
    }
    let t = &s["timing"];
    let jitter = f(&t["streaming_jitter_ms"][1]);
    let latency = f(&t["camera_to_estimate_ms"][0]);
    assert!(jitter.is_finite() && latency > 0.0 && latency.is_finite(), "{t}");
    let speed = f(&t["speedup"]);
    assert!((0.8..1.05).contains(&speed), "real time: rig/wall = {speed}");
    eprintln!("real time with 1 % corruption: jitter p99 {jitter:.2} ms, camera-to-estimate p50 {latency:.1} ms");
    let stdout = String::from_utf8_lossy(&o.stdout);
    assert!(
        stdout.contains("streaming jitter") && stdout.contains("camera-to-estimate"),
        "{stdout}"
    );
    // stdout is a pipe here: a plain progress line every 3 s of the run.
    let lines = stdout.lines().filter(|l| l.starts_with("progress: ")).count();
    let wall = f(&t["wall_time_s"]);
    assert!(
        lines as f64 >= (wall / 3.0).floor() - 1.0 && lines >= 2,
        "{lines} progress lines in {wall} s:\n{stdout}"
    );
}

#[test]
fn a_disconnect_mid_run_stops_the_motors_by_watchdog_and_leaves_readable_files() {
    let _one = serial();
    let tmp = tempfile::tempdir().expect("tmp");
    // Spin-up 2 s and settle 1 s after a 0.5 s lead: the transit runs from about 3.7 s.
    let o = tetherlab_owned(&dry_run_args(tmp.path(), 0.5, &["--sim-disconnect-at-s", "5.0"]));
    assert!(!o.status.success(), "an aborted run fails");
    let stderr = String::from_utf8_lossy(&o.stderr);
    assert!(
        stderr.contains("run aborted") && stderr.contains("disconnected"),
        "{stderr}"
    );
    let dir = run_dir(&o);
    let s = summary(&dir);
    assert_eq!(s["status"], "aborted");
    let why: AbortReason = serde_json::from_value(s["abort"].clone()).expect("an abort reason");
    assert!(
        matches!(why, AbortReason::Link { ref detail } if detail.contains("disconnected")),
        "{why:?}"
    );
    let sim_log = std::fs::read_to_string(dir.join("sim.log")).expect("sim.log");
    assert!(
        sim_log.contains("HeartbeatTimeout"),
        "the watchdog stopped the motors: {sim_log}"
    );
    csvs_readable(&dir);
    let frames = raw_angles(&dir.join("tracking.csv")).len();
    assert!(frames > 30, "{frames} frames recorded before the abort");
    let diff = replay_difference(&dir, &tmp.path().join("replay"));
    assert!(diff.is_none(), "replay differs: {diff:?}");
}

#[test]
fn dropped_camera_frames_are_flagged_and_the_run_completes() {
    let _one = serial();
    let tmp = tempfile::tempdir().expect("tmp");
    let o = tetherlab_owned(&dry_run_args(
        tmp.path(),
        1.0,
        &["--fast", "--sim-drop-frame-rate", "0.05"],
    ));
    assert!(o.status.success(), "{}", String::from_utf8_lossy(&o.stderr));
    let dir = run_dir(&o);
    let s = summary(&dir);
    assert_eq!(s["status"], "completed");
    let missing = f(&s["camera"]["frames_missing"]);
    assert!(missing > 5.0, "{missing} frames flagged missing");
    let gaps = s["camera"]["gaps"].as_array().expect("gaps").len();
    assert!(gaps > 5, "{gaps} gaps");
    let events = std::fs::read_to_string(dir.join("events.jsonl")).expect("events");
    assert!(
        events.matches("camera frames missing").count() >= gaps,
        "every gap is in events.jsonl"
    );
    let frames: Vec<u64> = raw_angles(&dir.join("tracking.csv")).iter().map(|r| r.0).collect();
    let jumps = frames.windows(2).filter(|w| w[1] > w[0] + 1).count();
    assert_eq!(jumps, gaps, "the gaps are visible in tracking.csv");
    for j in 0..2 {
        assert!(f(&s["truth"]["rms_filtered_rad"][j]) <= 5e-3);
    }
}

#[test]
fn sigint_is_a_controlled_stop() {
    let _one = serial();
    let tmp = tempfile::tempdir().expect("tmp");
    let mut cmd = Command::new(env!("CARGO_BIN_EXE_tetherlab"));
    cmd.args(dry_run_args(tmp.path(), 0.5, &[]))
        .stdout(std::process::Stdio::piped())
        .stderr(std::process::Stdio::piped());
    let mut child = common::logging_phases(&mut cmd).spawn().expect("starts");
    let stderr = common::Stderr::of(&mut child);
    // Into the transit, the reel a third of its way (12800 steps in all).
    stderr.wait_for("phase=Transit", Duration::from_secs(60));
    common::wait_for_reel(&tmp.path().join("runs"), 4_000, Duration::from_secs(10));
    let kill = Command::new("kill")
        .args(["-INT", &child.id().to_string()])
        .status()
        .expect("kill");
    assert!(kill.success());
    let o = child.wait_with_output().expect("exits");
    assert!(!o.status.success(), "a stopped run is not a completed one");
    let dir = run_dir(&o);
    let s = summary(&dir);
    assert_eq!(s["status"], "stopped");
    let why: AbortReason = serde_json::from_value(s["abort"].clone()).expect("an abort reason");
    assert_eq!(
        why,
        AbortReason::Operator {
            emergency: false,
            from: tetherlab::daemon::StopSource::Terminal
        }
    );
    csvs_readable(&dir);
    // No emergency stop or fail-safe during the run; the watchdog may fire
    // only once the daemon has closed the port, after the motion ended.
    let mut r = csv::Reader::from_path(dir.join("telemetry.csv")).expect("telemetry");
    let last_clock: u64 = r.records().last().expect("telemetry").expect("row")[1]
        .parse()
        .expect("clock");
    let sim_log = std::fs::read_to_string(dir.join("sim.log")).expect("sim.log");
    for l in sim_log
        .lines()
        .filter(|l| l.contains("shutdown") && !l.contains("Reset"))
    {
        let clock: u64 = l.rsplit(' ').next().and_then(|c| c.parse().ok()).expect("clock");
        assert!(
            l.contains("HeartbeatTimeout") && clock > last_clock,
            "a controlled stop needs no emergency stop: {l} (motion ended by MCU clock {last_clock})"
        );
    }
    // The reel halted short of its end; the table came to rest.
    let mut r = csv::Reader::from_path(dir.join("telemetry.csv")).expect("telemetry");
    let rows: Vec<(i64, i64)> = r
        .records()
        .map(|x| {
            let x = x.expect("row");
            (x[3].parse().expect("reel"), x[4].parse().expect("shaft"))
        })
        .collect();
    let &(reel, shaft) = rows.last().expect("telemetry");
    assert!(reel > 0 && reel < 12_800, "reel halted at {reel} of 12800 steps");
    // Full rate: 32000 steps per 6 s revolution; the last 20 ms telemetry interval shows it ramped down.
    let full = 32_000.0 / 6.0 * 0.02;
    let last = (shaft - rows[rows.len() - 2].1) as f64;
    assert!(
        last < 0.05 * full,
        "the table ramped down: {last} steps in the last 20 ms"
    );
    let events = std::fs::read_to_string(dir.join("events.jsonl")).expect("events");
    assert!(events.contains("controlled stop"), "the stop is logged");
}

#[test]
fn bad_config_and_profile_fields_are_named_before_anything_moves() {
    let _one = serial();
    let tmp = tempfile::tempdir().expect("tmp");
    let runs = tmp.path().join("runs");
    let profile = descent(tmp.path(), 3.6);
    // A bad field in the config: nothing starts at all.
    let cfg = short_config(tmp.path(), 0.5);
    let bad = tmp.path().join("bad.toml");
    let text = std::fs::read_to_string(&cfg)
        .expect("cfg")
        .replace("omega_radps = 1.0471975511965976", "omega_radps = -1.0");
    std::fs::write(&bad, text).expect("write");
    let o = tetherlab_owned(&args_for(&bad, &profile, &runs, &[]));
    let err = String::from_utf8_lossy(&o.stderr);
    assert!(!o.status.success());
    assert!(
        err.contains("bad.toml") && err.contains("main_shaft.omega_radps") && err.contains("expected"),
        "{err}"
    );
    assert!(!runs.exists(), "no run directory for a config that does not load");
    // A bad profile row: file and line.
    let bad_profile = tmp.path().join("bad.csv");
    std::fs::write(&bad_profile, "t_s,L1_m\n0,0.04\n1,0.5\n").expect("write");
    let o = tetherlab(&["dry-run", "--profile", bad_profile.to_str().expect("utf8")]);
    let err = String::from_utf8_lossy(&o.stderr);
    assert!(!o.status.success() && err.contains("bad.csv:3"), "{err}");
    // A profile too fast for the reel: refused in the verify state, before any motion.
    let fast = descent(tmp.path(), 0.5);
    let o = tetherlab_owned(&args_for(&cfg, &fast, &runs, &[]));
    let err = String::from_utf8_lossy(&o.stderr);
    assert!(!o.status.success());
    assert!(
        err.contains("descent_0.5.csv") && err.contains("L1dot_mps") && err.contains("expected"),
        "{err}"
    );
    let dir = std::fs::read_dir(&runs)
        .expect("runs")
        .next()
        .expect("one")
        .expect("entry")
        .path();
    let s = summary(&dir);
    assert_eq!(s["status"], "aborted");
    let telemetry = std::fs::read_to_string(dir.join("telemetry.csv")).expect("telemetry");
    assert_eq!(telemetry.lines().count(), 1, "no telemetry: nothing was streamed");
    assert!(
        !dir.join("commanded.csv").exists(),
        "refused before the motion was committed"
    );
}

#[test]
fn run_operates_a_rig_given_its_serial_port_and_camera() {
    let _one = serial();
    let tmp = tempfile::tempdir().expect("tmp");
    let cfg = short_config(tmp.path(), 0.5);
    let profile = descent(tmp.path(), 3.6);
    let sock = tmp.path().join("cam.sock");
    // The simulated rig started by hand, as a device would be plugged in.
    let sim = Path::new(env!("CARGO_BIN_EXE_tetherlab")).with_file_name("tetherlab-sim");
    let options = SimOptions {
        l1_start_m: Some(0.04),
        sim_time_scale: Some(8.0),
        camera_socket: Some(sock.clone()),
        calibration: Some(repo("calibration/paper-camera.toml")),
        ..SimOptions::default()
    };
    let child = SimChild::start(&sim, &options, None).expect("tetherlab-sim starts");
    let line = child.device.display().to_string();
    let camera = format!("unix:{}", sock.display());
    let runs = tmp.path().join("runs");
    let o = tetherlab(&[
        "run",
        "--config",
        cfg.to_str().expect("utf8"),
        "--profile",
        profile.to_str().expect("utf8"),
        "--port",
        line.trim(),
        "--camera",
        &camera,
        "--runs-dir",
        runs.to_str().expect("utf8"),
        "--name",
        "bench-rig",
    ]);
    drop(child);
    assert!(o.status.success(), "{}", String::from_utf8_lossy(&o.stderr));
    let dir = run_dir(&o);
    assert!(dir
        .file_name()
        .and_then(|n| n.to_str())
        .is_some_and(|n| n.ends_with("-bench-rig")));
    let s = summary(&dir);
    assert_eq!(
        (s["status"].as_str(), s["kind"].as_str()),
        (Some("completed"), Some("run"))
    );
    assert!(f(&s["reel"]["max_error_steps"]) <= 1.0);
    assert!(!dir.join("truth.csv").exists(), "truth is a dry-run file");
    let run_toml = std::fs::read_to_string(dir.join("run.toml")).expect("run.toml");
    assert!(
        run_toml.contains(line.trim()) && run_toml.contains(&camera),
        "{run_toml}"
    );
    csvs_readable(&dir);
}

#[test]
fn a_real_time_dry_run_on_the_firmware_in_qemu_meets_the_dry_run_acceptance() {
    let _one = serial();
    let image = common::qemu_image();
    let tmp = tempfile::tempdir().expect("tmp");
    let o = tetherlab_owned(&dry_run_args(
        tmp.path(),
        0.5,
        &["--mcu", "qemu", "--qemu-firmware", image.to_str().expect("utf8")],
    ));
    assert!(o.status.success(), "{}", String::from_utf8_lossy(&o.stderr));
    let dir = run_dir(&o);
    let s = summary(&dir);
    let (reel, release_ms) = assert_dry_run_acceptance("QEMU dry-run", &s);
    for file in DRY_RUN_FILES.iter().chain(&["qemu.log"]) {
        assert!(dir.join(file).is_file(), "no {file}");
    }
    csvs_readable(&dir);
    let run_toml = std::fs::read_to_string(dir.join("run.toml")).expect("run.toml");
    assert!(
        run_toml.contains("mcu_clock_hz = 25000000"),
        "the MCU was QEMU's: {run_toml}"
    );
    eprintln!(
        "QEMU dry-run: camera-truth {:.2}/{:.2} mrad, reel {reel:.2} steps, release {release_ms:+.3} ms, {:.2}x real time",
        1e3 * f(&s["truth"]["rms_filtered_rad"][0]),
        1e3 * f(&s["truth"]["rms_filtered_rad"][1]),
        f(&s["timing"]["speedup"])
    );
}
