//! `tetherlab dry-run --closed-loop` end to end, in real time on the
//! simulated rig (tetherlab-sim on a pty, its camera on a socket): a rig
//! that is not the model (friction x2, inclination +0.5 deg, masses +-10 %)
//! released misaligned, against the same run open loop; the records; the
//! replay's figure; and the refusals. Needs `cargo test --workspace --release`.

mod common;

use std::path::{Path, PathBuf};

use common::{run_dir, short_config, summary, tetherlab};

fn dry_run(tmp: &Path, config: &Path, profile: &Path, name: &str, extra: &[&str]) -> PathBuf {
    let truth = tmp.join("truth.toml");
    std::fs::write(
        &truth,
        "model = \"rig\"\ndamping_ratio = 0.0394\nphi_deg = 12.5\nm1_kg = 0.099\nm2_kg = 0.081\n",
    )
    .expect("write");
    let runs = tmp.join("runs");
    let mut args = vec![
        "dry-run",
        "--config",
        config.to_str().expect("utf-8"),
        "--profile",
        profile.to_str().expect("utf-8"),
        "--sim-params",
        truth.to_str().expect("utf-8"),
        "--sim-release-theta1-rad",
        "0.03",
        "--sim-release-theta2-rad",
        "-0.03",
        "--runs-dir",
        runs.to_str().expect("utf-8"),
        "--name",
        name,
    ];
    args.extend_from_slice(extra);
    let out = tetherlab(&args);
    assert!(
        out.status.success(),
        "{}\n{}",
        String::from_utf8_lossy(&out.stdout),
        String::from_utf8_lossy(&out.stderr)
    );
    run_dir(&out)
}

/// `motion.csv` replayed gives the reel's position, within one step, at
/// every telemetry sample of the simulated MCU (its own count of its steps).
fn executed_matches_telemetry(run: &Path) {
    use firmware_protocol::message::Axis;
    let e = tetherlab::daemon::executed::Executed::read(&run.join("motion.csv")).expect("motion.csv replays");
    let mut rd = csv::Reader::from_path(run.join("telemetry.csv")).expect("telemetry.csv");
    let mut samples = 0;
    // The L1(t) a simulation integrates (identify's, the summary's) from
    // knots every INTEGRATION_KNOTS_S: within 1.5 steps of the MCU too.
    let scale = e.scale[Axis::Reel].expect("the reel's scale");
    let tf = e.run_time_s(e.steps[Axis::Reel].last().expect("steps").0);
    let smooth = e
        .reel_profile(0.0, tf, tetherlab::daemon::executed::INTEGRATION_KNOTS_S)
        .expect("an L1(t)");
    for rec in rd.deserialize::<std::collections::HashMap<String, String>>() {
        let rec = rec.expect("a telemetry row");
        let clock: u64 = rec["mcu_clock"].parse().expect("mcu_clock");
        let steps: i32 = rec["reel_steps"].parse().expect("reel_steps");
        let rebuilt = e
            .position_at(Axis::Reel, clock)
            .unwrap_or_else(|| panic!("{}: no reel position at clock {clock}", run.display()));
        assert!(
            (rebuilt - steps).abs() <= 1,
            "{}: at clock {clock} the MCU was at {steps}, motion.csv gives {rebuilt}",
            run.display()
        );
        let t = e.run_time_s(clock);
        if (0.0..=tf).contains(&t) {
            let l1 = tetherlab::profile::Profile::at(&smooth, t).l1_m;
            let off = scale.steps(l1) - f64::from(steps);
            assert!(
                off.abs() <= 1.5,
                "{}: at {t:.3} s the spline is {off:.2} steps off",
                run.display()
            );
        }
        samples += 1;
    }
    assert!(samples > 100, "{samples} telemetry samples");
}

#[test]
fn a_closed_loop_dry_run_re_plans_from_the_camera_and_leaves_less_libration_than_open_loop() {
    let sim = Path::new(env!("CARGO_BIN_EXE_tetherlab")).with_file_name("tetherlab-sim");
    assert!(
        sim.is_file(),
        "{} is missing: run `cargo test --workspace --release`",
        sim.display()
    );
    let tmp = tempfile::tempdir().expect("tmp");
    let config = short_config(tmp.path(), 1.0);
    let plan = tmp.path().join("descent.csv");
    let out = tetherlab(&[
        "plan",
        "--model",
        "rig",
        "--direction",
        "descent",
        "--tf-orbits",
        "0.6",
        "--terminal",
        "all",
        "--out",
        plan.to_str().expect("utf-8"),
    ]);
    assert!(out.status.success(), "{}", String::from_utf8_lossy(&out.stderr));

    let open = dry_run(tmp.path(), &config, &plan, "open", &[]);
    let closed = dry_run(tmp.path(), &config, &plan, "closed", &["--closed-loop"]);
    let (so, sc) = (summary(&open), summary(&closed));
    assert_eq!(sc["status"], "completed");
    assert!(so.get("closed_loop").is_none());
    let cl = &sc["closed_loop"];
    let n = |k: &str| cl[k].as_u64().unwrap_or_else(|| panic!("closed_loop.{k} in {cl}"));
    let accepted = n("accepted");
    assert!(accepted >= 10, "{cl}");
    assert_eq!(
        n("replans"),
        accepted + n("late") + n("failed") + n("rejected") + n("worse") + n("not_delivered")
    );
    let p99 = cl["solve_ms"][1].as_f64().expect("solve p99");
    assert!(p99 > 0.0 && p99.is_finite(), "{cl}");
    // Every re-plan is a line of replans.jsonl; those in force carry their profile.
    let text = std::fs::read_to_string(closed.join("replans.jsonl")).expect("replans.jsonl");
    let lines: Vec<serde_json::Value> = text
        .lines()
        .map(|l| serde_json::from_str(l).expect("a JSON line"))
        .collect();
    assert_eq!(lines.len() as u64, n("replans"));
    for l in &lines {
        assert!(
            l["at_s"].is_number() && l["cut_s"].is_number() && l["solve_ms"].is_number(),
            "{l}"
        );
        assert_eq!(l["estimate"]["angles"].as_array().map(Vec::len), Some(4), "{l}");
        if l["outcome"] == "accepted" {
            let t = l["profile"]["t_s"].as_array().expect("profile");
            assert_eq!(t[0].as_f64(), l["cut_s"].as_f64());
        }
    }
    // The reel followed what it was commanded, re-plans included.
    let reel_err = sc["reel"]["max_error_steps"].as_f64().expect("reel");
    assert!(reel_err <= 1.5, "{reel_err}");
    // The executed motion rebuilds the reel to the step, cuts included.
    for run in [&open, &closed] {
        executed_matches_telemetry(run);
    }
    let motion = std::fs::read_to_string(closed.join("motion.csv")).expect("motion.csv");
    let cuts = motion.lines().filter(|l| l.contains(",replaced,reel,")).count();
    assert!(cuts as u64 >= accepted, "{cuts} cuts for {accepted} re-plans in force");
    // Against the same rig open loop, both residual amplitudes (camera, zero-phase) are smaller.
    let amp = |s: &serde_json::Value, j: usize| s["residual_amplitude_rad"][j].as_f64().expect("amplitude");
    eprintln!(
        "residual amplitude open [{:.1}, {:.1}] mrad, closed [{:.1}, {:.1}] mrad; {accepted} re-plans in force, solve p99 {p99:.1} ms",
        amp(&so, 0) * 1e3,
        amp(&so, 1) * 1e3,
        amp(&sc, 0) * 1e3,
        amp(&sc, 1) * 1e3
    );
    for j in 0..2 {
        assert!(
            amp(&sc, j) < 0.8 * amp(&so, j),
            "th{}: {} vs {}",
            j + 1,
            amp(&sc, j),
            amp(&so, j)
        );
    }
    // The replay of the run draws the realised profile against the original.
    let replay = tmp.path().join("replay");
    let out = tetherlab(&[
        "replay",
        closed.to_str().expect("utf-8"),
        "--out",
        replay.to_str().expect("utf-8"),
    ]);
    assert!(out.status.success(), "{}", String::from_utf8_lossy(&out.stderr));
    assert!(String::from_utf8_lossy(&out.stdout).contains(&format!("closed loop: {accepted} re-plans in force")));
    let png = std::fs::read(replay.join("profile.png")).expect("profile.png");
    assert!(png.starts_with(b"\x89PNG") && png.len() > 20_000);
}

#[test]
fn the_closed_loop_refuses_virtual_time_and_a_profile_that_does_not_end_where_the_model_does() {
    let tmp = tempfile::tempdir().expect("tmp");
    let plan = tmp.path().join("short.csv");
    // Rest to rest within the reel's limits, but it stops at 0.30 m.
    let mut csv = String::from("t_s,L1_m,L1dot_mps,L1ddot_mps2\n");
    for k in 0..=60 {
        let (t, tf, d) = (f64::from(k) * 0.05, 3.0, 0.26);
        let s = t / tf;
        let l = 0.04 + d * (3.0 * s * s - 2.0 * s * s * s);
        let v = d * (6.0 * s - 6.0 * s * s) / tf;
        let a = d * (6.0 - 12.0 * s) / (tf * tf);
        csv.push_str(&format!("{t},{l},{v},{a}\n"));
    }
    std::fs::write(&plan, csv).expect("write");
    let fast = tetherlab(&[
        "dry-run",
        "--profile",
        plan.to_str().expect("utf-8"),
        "--closed-loop",
        "--fast",
    ]);
    let err = String::from_utf8_lossy(&fast.stderr);
    assert!(
        !fast.status.success() && err.contains("--closed-loop runs in real time"),
        "{err}"
    );
    let runs = tmp.path().join("runs");
    let out = tetherlab(&[
        "dry-run",
        "--profile",
        plan.to_str().expect("utf-8"),
        "--closed-loop",
        "--runs-dir",
        runs.to_str().expect("utf-8"),
    ]);
    let err = String::from_utf8_lossy(&out.stderr);
    assert!(!out.status.success(), "{err}");
    assert!(
        err.contains("--closed-loop: the profile runs from L1 = 0.0400 m to 0.3000 m") && err.contains("0.3600 m"),
        "{err}"
    );
}
