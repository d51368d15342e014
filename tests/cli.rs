//! `tetherlab simulate` and `tetherlab inclination` as a user runs them:
//! agreement with the independent SciPy reference, the output files, and
//! clear errors on bad input.

mod common;

use common::tetherlab;

use std::path::Path;

const DATA: &str = concat!(env!("CARGO_MANIFEST_DIR"), "/tests/data");

fn read_csv(path: &Path) -> (Vec<String>, Vec<Vec<f64>>) {
    let mut rdr = csv::Reader::from_path(path).expect("csv opens");
    let header = rdr.headers().expect("header").iter().map(str::to_owned).collect();
    let rows = rdr
        .records()
        .map(|r| r.expect("record").iter().map(|v| v.parse().expect("number")).collect())
        .collect();
    (header, rows)
}

fn column(header: &[String], name: &str) -> usize {
    header
        .iter()
        .position(|h| h == name)
        .unwrap_or_else(|| panic!("no column {name}"))
}

/// Runs simulate with `args` and compares with `reference_<case>.csv` from SciPy.
fn check_against_scipy(case: &str, args: &[&str]) {
    let dir = tempfile::tempdir().expect("tempdir");
    let out = dir.path().to_str().expect("utf8");
    let mut all = vec!["simulate", "--samples", "201", "--out", out];
    all.extend_from_slice(args);
    let run = tetherlab(&all);
    assert!(run.status.success(), "{case}: {}", String::from_utf8_lossy(&run.stderr));
    let (h, ours) = read_csv(&dir.path().join("trajectory.csv"));
    let (rh, reference) = read_csv(&Path::new(DATA).join(format!("reference_{case}.csv")));
    assert_eq!(ours.len(), reference.len(), "{case}: sample count");
    let mut worst = [0.0_f64; 3];
    for (a, b) in ours.iter().zip(&reference) {
        assert!((a[column(&h, "t_s")] - b[column(&rh, "t_s")]).abs() < 1e-9 * b[0].max(1.0));
        for (k, name) in ["theta1_rad", "theta2_rad"].iter().enumerate() {
            worst[k] = worst[k].max((a[column(&h, name)] - b[column(&rh, name)]).abs());
        }
        let t_ref = b[column(&rh, "T_N")];
        worst[2] = worst[2].max((a[column(&h, "T_N")] - t_ref).abs() / t_ref.abs());
    }
    assert!(
        worst[0] < 1e-6 && worst[1] < 1e-6,
        "{case}: max angle differences {:e}, {:e} rad",
        worst[0],
        worst[1]
    );
    assert!(worst[2] < 1e-6, "{case}: max relative T difference {:e}", worst[2]);
}

#[test]
fn constant_speed_transits_agree_with_scipy_on_both_models() {
    // The paper's ideal steps (the orbit's constant speed; on the rig, asked for).
    for (case, model, direction, tf) in [
        ("orbit_descent_constant", "orbit", "descent", "0.8"),
        ("orbit_ascent_constant", "orbit", "ascent", "0.6"),
        ("rig_descent_constant", "rig", "descent", "0.8"),
        ("rig_ascent_constant", "rig", "ascent", "1.0"),
    ] {
        check_against_scipy(
            case,
            &[
                "--model",
                model,
                "--direction",
                direction,
                "--tf-orbits",
                tf,
                "--ideal-steps",
            ],
        );
    }
    // The reel's smooth ramps, at a given peak: SciPy integrates its own
    // raised-cosine profile.
    check_against_scipy(
        "rig_descent_ramped",
        &[
            "--model",
            "rig",
            "--direction",
            "descent",
            "--tf-orbits",
            "0.8",
            "--ramp-mps2",
            "1.0",
        ],
    );
}

#[test]
fn sampled_profiles_agree_with_scipy_on_both_models() {
    for (case, model) in [("rig_ascent_cubic", "rig"), ("orbit_descent_cubic", "orbit")] {
        let profile = format!("{DATA}/profile_{case}.csv");
        check_against_scipy(case, &["--model", model, "--profile", &profile]);
    }
}

#[test]
fn json_summary_and_plot_are_written() {
    let dir = tempfile::tempdir().expect("tempdir");
    let out = dir.path().to_str().expect("utf8");
    let run = tetherlab(&[
        "simulate",
        "--model",
        "rig",
        "--direction",
        "descent",
        "--tf-orbits",
        "0.8",
        "--observe-orbits",
        "0.5",
        "--out",
        out,
        "--json",
    ]);
    assert!(run.status.success(), "{}", String::from_utf8_lossy(&run.stderr));
    let v: serde_json::Value = serde_json::from_slice(&run.stdout).expect("stdout is one JSON object");
    for key in [
        "theta1_tf_rad",
        "theta2_tf_rad",
        "theta1dot_tf_radps",
        "theta2dot_tf_radps",
        "theta1dot_tf_after_stop_radps",
        "theta2dot_tf_after_stop_radps",
        "theta1_peak_abs_rad",
        "theta1_peak_t_orbits",
        "theta2_peak_abs_rad",
        "theta2_peak_t_orbits",
        "T_min_N",
        "T_min_t_orbits",
    ] {
        assert!(
            v[key].as_f64().is_some_and(f64::is_finite),
            "{key} missing or not a number in {v}"
        );
    }
    // The rig hangs the climber with T = m1 (g sin phi - omega^2 cos^2 phi (R - L1)) > 0 at rest.
    assert!(v["T_min_N"].as_f64().expect("number") > 0.0);
    let (h, rows) = read_csv(&dir.path().join("trajectory.csv"));
    assert_eq!(
        h.join(","),
        "t_s,t_orbits,L1_m,L1dot_mps,L1ddot_mps2,theta1_rad,theta2_rad,theta1dot_radps,theta2dot_radps,T_N,T2_N",
        "trajectory.csv's documented columns"
    );
    assert_eq!(
        rows.len(),
        1001 + 625,
        "1001 transit rows and 0.5 orbit of observation at the same spacing"
    );
    let t_orbits = column(&h, "t_orbits");
    assert!((rows[rows.len() - 1][t_orbits] - 1.3).abs() < 1e-3);
    let png = std::fs::read(dir.path().join("trajectory.png")).expect("plot written");
    assert_eq!(&png[1..4], b"PNG");
    assert!(png.len() > 10_000, "a real plot, {} bytes", png.len());
}

#[test]
fn bad_profile_csv_names_file_line_and_problem() {
    let dir = tempfile::tempdir().expect("tempdir");
    for (content, line, problem) in [
        ("t_s,L1dot_mps\n0,0\n", 1, "missing column `L1_m`"),
        ("t_s,L1_m\n0,0.1\n1,0.2\n0.5,0.3\n", 4, "does not increase"),
        ("t_s,L1_m\n0,0.1\n1,nan\n", 3, "not a finite number"),
        ("t_s,L1_m\n0,0.1\n1,0.5\n", 3, "outside (0, L)"),
    ] {
        let path = dir.path().join("bad.csv");
        std::fs::write(&path, content).expect("write");
        let run = tetherlab(&[
            "simulate",
            "--model",
            "rig",
            "--profile",
            path.to_str().expect("utf8"),
            "--out",
            dir.path().to_str().expect("utf8"),
        ]);
        assert!(!run.status.success());
        let err = String::from_utf8_lossy(&run.stderr);
        let want = format!("{}:{line}:", path.display());
        assert!(
            err.contains(&want) && err.contains(problem),
            "expected `{want}` and `{problem}` in: {err}"
        );
    }
}

#[test]
fn params_file_errors_and_model_mismatch_are_reported() {
    let dir = tempfile::tempdir().expect("tempdir");
    let path = dir.path().join("rig.toml");
    std::fs::write(&path, "model = \"rig\"\nphi_degrees = 12\n").expect("write");
    let p = path.to_str().expect("utf8");
    let run = tetherlab(&[
        "simulate",
        "--params",
        p,
        "--direction",
        "descent",
        "--tf-orbits",
        "0.8",
    ]);
    let err = String::from_utf8_lossy(&run.stderr);
    assert!(
        !run.status.success() && err.contains("rig.toml") && err.contains("phi_degrees"),
        "{err}"
    );

    std::fs::write(&path, "model = \"rig\"\ndamping_ratio = 0\n").expect("write");
    let run = tetherlab(&[
        "simulate",
        "--model",
        "orbit",
        "--params",
        p,
        "--direction",
        "descent",
        "--tf-orbits",
        "0.8",
    ]);
    let err = String::from_utf8_lossy(&run.stderr);
    assert!(!run.status.success() && err.contains("disagrees"), "{err}");
}

#[test]
fn inclination_command_prints_12_19_deg_for_the_paper_rig() {
    let run = tetherlab(&["inclination"]);
    assert!(run.status.success());
    let text = String::from_utf8_lossy(&run.stdout);
    let phi: f64 = text
        .lines()
        .find_map(|l| l.strip_prefix("phi_eq47_deg = "))
        .expect("phi line")
        .parse()
        .expect("number");
    assert!((phi - 12.19).abs() <= 0.01, "{text}");

    let dir = tempfile::tempdir().expect("tempdir");
    let path = dir.path().join("rig.toml");
    std::fs::write(&path, "model = \"rig\"\nr_m = 0.9\n").expect("write");
    let run = tetherlab(&["inclination", "--params", path.to_str().expect("utf8")]);
    let text = String::from_utf8_lossy(&run.stdout);
    assert!(
        run.status.success() && !text.contains("12.1877"),
        "R changes the angle: {text}"
    );
}
