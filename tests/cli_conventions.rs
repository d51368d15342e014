//! The command line's conventions as scripts and people meet them: exit
//! codes that tell bad input from a refusal, no colour codes in a log file,
//! and messages that name only flags that exist.

mod common;

use common::tetherlab;

fn stderr(o: &std::process::Output) -> String {
    String::from_utf8_lossy(&o.stderr).into_owned()
}

#[test]
fn exit_codes_tell_usage_bad_input_and_refusal_apart() {
    let dir = tempfile::tempdir().expect("tempdir");
    // Usage: clap's 2.
    assert_eq!(tetherlab(&["plan", "--no-such-flag"]).status.code(), Some(2));
    // Bad input: 1, naming the file.
    let missing = dir.path().join("missing.csv");
    let o = tetherlab(&["check-profile", missing.to_str().expect("utf8"), "--model", "rig"]);
    assert_eq!(o.status.code(), Some(1), "{}", stderr(&o));
    assert!(stderr(&o).contains("missing.csv"));
    // Infeasible or refused: 3. A profile off the limits...
    let fast = dir.path().join("fast.csv");
    std::fs::write(&fast, "t_s,L1_m\n0,0.04\n0.5,0.25\n1.0,0.36\n").expect("write");
    let o = tetherlab(&["check-profile", fast.to_str().expect("utf8"), "--model", "rig"]);
    assert_eq!(o.status.code(), Some(3), "{}", stderr(&o));
    // ...and a tension bound no plan can meet.
    let out = dir.path().join("p.csv");
    let o = tetherlab(&[
        "plan",
        "--model",
        "rig",
        "--direction",
        "descent",
        "--tf-orbits",
        "0.6",
        "--min-tension-n",
        "0.115",
        "--out",
        out.to_str().expect("utf8"),
    ]);
    assert_eq!(o.status.code(), Some(3), "{}", stderr(&o));
}

#[test]
fn no_colour_codes_when_stderr_is_not_a_terminal() {
    let dir = tempfile::tempdir().expect("tempdir");
    let fast = dir.path().join("fast.csv");
    std::fs::write(&fast, "t_s,L1_m\n0,0.04\n0.5,0.25\n1.0,0.36\n").expect("write");
    // A dry-run refused before any motion logs errors through tracing.
    let o = tetherlab(&[
        "dry-run",
        "--fast",
        "--profile",
        fast.to_str().expect("utf8"),
        "--runs-dir",
        dir.path().join("runs").to_str().expect("utf8"),
    ]);
    assert_eq!(o.status.code(), Some(3), "{}", stderr(&o));
    let err = stderr(&o);
    assert!(err.contains("ERROR"), "{err}");
    assert!(!err.contains('\u{1b}'), "ANSI escapes in a pipe: {err:?}");
    // The refused run still records what it was asked to do.
    let run = std::fs::read_dir(dir.path().join("runs"))
        .expect("runs")
        .next()
        .expect("a run directory")
        .expect("entry")
        .path();
    for f in ["run.toml", "profile.csv", "summary.json"] {
        assert!(run.join(f).is_file(), "a refused run keeps {f}");
    }
}

#[test]
fn inclination_names_only_its_own_flags_and_speaks_json() {
    let dir = tempfile::tempdir().expect("tempdir");
    let orbit = dir.path().join("orbit.toml");
    std::fs::write(&orbit, "model = \"orbit\"\n").expect("write");
    let o = tetherlab(&["inclination", "--params", orbit.to_str().expect("utf8")]);
    assert_eq!(o.status.code(), Some(1));
    let err = stderr(&o);
    assert!(
        err.contains("orbit.toml") && err.contains("model = \"rig\"") && !err.contains("--model"),
        "{err}"
    );
    let o = tetherlab(&["inclination", "--json"]);
    assert!(o.status.success(), "{}", stderr(&o));
    let v: serde_json::Value = serde_json::from_slice(&o.stdout).expect("one JSON object");
    let phi = v["phi_eq47_deg"].as_f64().expect("phi");
    assert!(phi > 0.0 && phi < 90.0, "{v}");
    assert_eq!(v["configured_phi_deg"], 12.0);
}

#[test]
fn check_profile_replay_and_reproduce_speak_json() {
    let dir = tempfile::tempdir().expect("tempdir");
    let fast = dir.path().join("fast.csv");
    std::fs::write(&fast, "t_s,L1_m\n0,0.04\n0.5,0.25\n1.0,0.36\n").expect("write");
    let o = tetherlab(&[
        "check-profile",
        fast.to_str().expect("utf8"),
        "--model",
        "rig",
        "--json",
    ]);
    assert_eq!(o.status.code(), Some(3));
    let v: serde_json::Value = serde_json::from_slice(&o.stdout).expect("one JSON object");
    assert_eq!(v["feasible"], false);
    let quantities: Vec<&str> = v["violations"]
        .as_array()
        .expect("violations")
        .iter()
        .filter_map(|x| x["quantity"].as_str())
        .collect();
    assert!(quantities.contains(&"L1dot_mps"), "{v}");

    let data = concat!(env!("CARGO_MANIFEST_DIR"), "/tests/data/cv_synthetic");
    let o = tetherlab(&[
        "replay",
        &format!("{data}/video.avi"),
        "--calibration",
        &format!("{data}/calibration.toml"),
        "--out",
        dir.path().join("replay").to_str().expect("utf8"),
        "--json",
    ]);
    assert!(o.status.success(), "{}", stderr(&o));
    let v: serde_json::Value = serde_json::from_slice(&o.stdout).expect("one JSON object");
    assert_eq!(v["frames_read"], 35);
    assert_eq!(v["frame_times_guessed"], false);

    let o = tetherlab(&[
        "reproduce",
        "--model",
        "rig",
        "--out",
        dir.path().join("rep").to_str().expect("utf8"),
        "--json",
    ]);
    assert!(o.status.success(), "{}", stderr(&o));
    let v: serde_json::Value = serde_json::from_slice(&o.stdout).expect("one JSON object");
    let rows = v["rows"].as_array().expect("rows");
    assert_eq!(rows.len(), 12, "6 cases, constant and optimal");
    assert!(
        rows.iter().all(|r| r["theta1_tf_rad"].is_f64() && r["model"] == "rig"),
        "{v}"
    );
}
