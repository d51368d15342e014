//! `tetherlab plan`, `check-profile` and `reproduce` as a user runs them.

mod common;

use common::tetherlab;

use std::process::Output;

fn stderr(o: &Output) -> String {
    String::from_utf8_lossy(&o.stderr).into_owned()
}

#[test]
fn plan_writes_profile_and_report_that_simulate_reads_back() {
    let dir = tempfile::tempdir().expect("tempdir");
    let csv = dir.path().join("profile.csv");
    let c = csv.to_str().expect("utf8");
    let run = tetherlab(&[
        "plan",
        "--model",
        "rig",
        "--direction",
        "ascent",
        "--tf-orbits",
        "0.8",
        "--out",
        c,
        "--json",
        "--plot",
    ]);
    assert!(run.status.success(), "{}", stderr(&run));
    let report: serde_json::Value = serde_json::from_slice(&run.stdout).expect("one JSON object");
    let on_disk: serde_json::Value =
        serde_json::from_str(&std::fs::read_to_string(dir.path().join("profile.json")).expect("profile.json"))
            .expect("json");
    assert_eq!(report, on_disk);
    for key in [
        "J",
        "J_terminal",
        "J_control",
        "T_min_N",
        "T_min_t_orbits",
        "kkt_residual",
        "constraint_residual",
        "wall_s",
        "iterations",
    ] {
        assert!(report[key].is_number(), "{key} in {report}");
    }
    assert_eq!(report["model"], "rig");
    assert_eq!(report["request"]["terminal"], "paper");
    assert!(
        report["violations"].as_array().is_some_and(Vec::is_empty),
        "{}",
        report["violations"]
    );
    let j = report["J"].as_f64().expect("J");
    let parts = report["J_terminal"].as_f64().expect("J_terminal") + report["J_control"].as_f64().expect("J_control");
    assert!((j - parts).abs() < 1e-12 * j);

    let text = std::fs::read_to_string(&csv).expect("csv");
    let mut lines = text.lines();
    assert_eq!(
        lines.next(),
        Some("t_s,L1_m,L1dot_mps,L1ddot_mps2,theta1_rad,theta2_rad,theta1dot_radps,theta2dot_radps,T_N"),
        "the planned profile's documented columns"
    );
    assert_eq!(lines.count(), 1001);
    assert!(std::fs::metadata(csv.with_extension("png")).expect("plot").len() > 10_000);

    let sim = tetherlab(&[
        "simulate",
        "--model",
        "rig",
        "--profile",
        c,
        "--json",
        "--out",
        dir.path().join("sim").to_str().expect("utf8"),
    ]);
    assert!(sim.status.success(), "{}", stderr(&sim));
    let s: serde_json::Value = serde_json::from_slice(&sim.stdout).expect("json");
    let term = &report["terminal_state"];
    for (a, b) in [("theta1_tf_rad", "theta1_rad"), ("theta2_tf_rad", "theta2_rad")] {
        let d = (s[a].as_f64().expect("num") - term[b].as_f64().expect("num")).abs();
        assert!(d < 1e-6, "{a}: simulate vs plan differ by {d:e}");
    }
    let check = tetherlab(&["check-profile", c, "--model", "rig"]);
    assert!(check.status.success(), "{}", stderr(&check));
}

#[test]
fn scale_to_rig_replays_the_orbit_plan_in_normalised_units() {
    let dir = tempfile::tempdir().expect("tempdir");
    let orbit_csv = dir.path().join("orbit").join("profile.csv");
    let rig_csv = dir.path().join("rig").join("profile.csv");
    for (csv, extra) in [(&orbit_csv, vec![]), (&rig_csv, vec!["--scale-to", "rig"])] {
        let mut args = vec![
            "plan",
            "--model",
            "orbit",
            "--direction",
            "descent",
            "--tf-orbits",
            "1.0",
            "--out",
            csv.to_str().expect("utf8"),
        ];
        args.extend(extra);
        let run = tetherlab(&args);
        assert!(run.status.success(), "{}", stderr(&run));
    }
    let read = |p: &std::path::Path| -> Vec<Vec<f64>> {
        let mut r = csv::Reader::from_path(p).expect("csv");
        r.records()
            .map(|x| x.expect("row").iter().map(|v| v.parse().expect("num")).collect())
            .collect()
    };
    let (o, r) = (read(&orbit_csv), read(&rig_csv));
    assert_eq!(o.len(), r.len());
    let (t_orbit, t_rig, l_orbit, l_rig) = (o[o.len() - 1][0], r[r.len() - 1][0], 1.0e5, 0.40);
    assert!((t_rig - 6.0).abs() < 1e-9, "one rig orbit is 6 s: {t_rig}");
    for (a, b) in o.iter().zip(&r).step_by(50) {
        assert!((a[0] / t_orbit - b[0] / t_rig).abs() < 1e-12);
        assert!(
            (a[1] / l_orbit - b[1] / l_rig).abs() < 1e-12,
            "L1/L differs at t/T = {}",
            a[0] / t_orbit
        );
    }
    let report: serde_json::Value =
        serde_json::from_str(&std::fs::read_to_string(rig_csv.with_extension("json")).expect("json")).expect("json");
    assert_eq!(report["model"], "rig");
    assert_eq!(report["planned_on"], "orbit");
}

#[test]
fn bad_plan_requests_exit_non_zero_and_write_nothing() {
    let dir = tempfile::tempdir().expect("tempdir");
    let csv = dir.path().join("p.csv");
    let c = csv.to_str().expect("utf8");
    let cases: [(&[&str], &str); 5] = [
        (&["--tf-orbits", "0.6", "--max-iterations", "2"], "did not converge"),
        (&["--tf-orbits", "0"], "tf-orbits"),
        (&["--tf-orbits", "0.6", "--weights", "25,-1,2.5e6,2.5e6"], "w2"),
        (&["--tf-orbits", "0.6", "--min-tension-n", "0.2"], "infeasible"),
        (&["--tf-orbits", "0.6", "--weights", "25,25"], "weights"),
    ];
    for (extra, want) in cases {
        let mut args = vec!["plan", "--model", "rig", "--direction", "descent", "--out", c];
        args.extend_from_slice(extra);
        let run = tetherlab(&args);
        assert!(!run.status.success(), "{extra:?} must fail");
        assert!(
            stderr(&run).contains(want),
            "{extra:?}: expected `{want}` in {}",
            stderr(&run)
        );
        assert!(
            !csv.exists() && !dir.path().join("p.json").exists(),
            "{extra:?} left a profile behind"
        );
    }
    let params = dir.path().join("wide.toml");
    std::fs::write(&params, "model = \"rig\"\ne_m = 0.2\n").expect("write");
    let run = tetherlab(&[
        "plan",
        "--params",
        params.to_str().expect("utf8"),
        "--direction",
        "descent",
        "--tf-orbits",
        "0.6",
        "--out",
        c,
    ]);
    assert!(
        !run.status.success() && stderr(&run).contains("e_m"),
        "{}",
        stderr(&run)
    );
}

#[test]
fn check_profile_lists_each_violation_with_time_and_value() {
    let dir = tempfile::tempdir().expect("tempdir");
    // Too fast for the default reel (0.30 m/s) and running into the end margin (0.04 m).
    let csv = dir.path().join("fast.csv");
    std::fs::write(&csv, "t_s,L1_m\n0,0.04\n0.5,0.25\n1.0,0.38\n").expect("write");
    let run = tetherlab(&["check-profile", csv.to_str().expect("utf8"), "--model", "rig"]);
    assert!(!run.status.success());
    let err = stderr(&run);
    assert!(err.contains("L1dot_mps") && err.contains("L1_m ="), "{err}");
    assert!(err.contains("at t ="), "{err}");
}

#[test]
fn reproduce_writes_table_and_figures() {
    let dir = tempfile::tempdir().expect("tempdir");
    let run = tetherlab(&[
        "reproduce",
        "--model",
        "rig",
        "--out",
        dir.path().to_str().expect("utf8"),
    ]);
    assert!(run.status.success(), "{}", stderr(&run));
    let table = std::fs::read_to_string(dir.path().join("table1.csv")).expect("table");
    assert_eq!(
        table.lines().count(),
        1 + 12,
        "12 rows: 3 tf x 2 directions x 2 profiles"
    );
    let pngs = std::fs::read_dir(dir.path())
        .expect("dir")
        .filter(|e| {
            e.as_ref()
                .is_ok_and(|e| e.path().extension().is_some_and(|x| x == "png"))
        })
        .count();
    assert_eq!(pngs, 6);
    assert!(std::fs::read_to_string(dir.path().join("table1.md"))
        .expect("md")
        .contains("| rig | descent | 0.6 | optimal |"));
}

#[test]
fn a_plan_with_a_tension_bound_passes_that_bound_in_check_profile() {
    // tf = 0.6 orbit with 0.1 N: the planner's T dips 3e-5 N below the bound
    // between its nodes, which check-profile and the daemon refused.
    let dir = tempfile::tempdir().expect("tempdir");
    let csv = dir.path().join("tight.csv");
    let c = csv.to_str().expect("utf8");
    let plan = tetherlab(&[
        "plan",
        "--model",
        "rig",
        "--direction",
        "descent",
        "--tf-orbits",
        "0.6",
        "--min-tension-n",
        "0.1",
        "--out",
        c,
    ]);
    assert!(plan.status.success(), "{}", stderr(&plan));
    assert!(!stderr(&plan).contains("infeasible"), "{}", stderr(&plan));
    let check = tetherlab(&["check-profile", c, "--model", "rig", "--min-tension-n", "0.1"]);
    assert!(check.status.success(), "{}", stderr(&check));
}

#[test]
fn check_profile_refuses_a_speed_step_from_rest_and_passes_the_reels_ramp() {
    let dir = tempfile::tempdir().expect("tempdir");
    // The constant-speed descent with the paper's ideal steps: 0.089 m/s from rest.
    let step = dir.path().join("step.csv");
    let v = 0.32 / 3.6;
    let rows: String = (0..=100)
        .map(|k| {
            let t = 3.6 * f64::from(k) / 100.0;
            format!("{t},{},{v}\n", 0.04 + v * t)
        })
        .collect();
    std::fs::write(&step, format!("t_s,L1_m,L1dot_mps\n{rows}")).expect("write");
    let run = tetherlab(&["check-profile", step.to_str().expect("utf8"), "--model", "rig"]);
    assert!(!run.status.success());
    let err = stderr(&run);
    assert_eq!(
        err.matches("L1dot_step_mps = 8.888889e-2").count(),
        2,
        "at 0 and at tf: {err}"
    );
    // The same transit as the reel runs it: smooth ramps within its limit
    // that keep the tethers taut.
    let ramp = dir.path().join("ramp.csv");
    let model =
        tetherlab::dynamics::Model::new(&tetherlab::dynamics::ModelParams::preset("rig-paper").expect("preset"));
    let p =
        tetherlab::check::reel_constant_speed(&model, tetherlab::profile::Direction::Descent, 3.6).expect("feasible");
    let peak = p.ramp_mps2.expect("ramped");
    assert!(
        peak > 0.5 && peak < 2.0,
        "the tension, not the reel's 2 m/s^2, limits a descent's ramp: {peak}"
    );
    tetherlab::profile::write_csv(std::fs::File::create(&ramp).expect("create"), &p, 201).expect("write");
    let run = tetherlab(&["check-profile", ramp.to_str().expect("utf8"), "--model", "rig"]);
    assert!(run.status.success(), "{}", stderr(&run));
    // A speed that jumps between rows while L1ddot says 0 breaks the acceleration limit.
    let jump = dir.path().join("jump.csv");
    std::fs::write(
        &jump,
        "t_s,L1_m,L1dot_mps,L1ddot_mps2\n0,0.04,0,0\n1,0.04,0,0\n1.01,0.0405,0.1,0\n2,0.1395,0.1,0\n2.1,0.1445,0,0\n3,0.1445,0,0\n",
    )
    .expect("write");
    let run = tetherlab(&["check-profile", jump.to_str().expect("utf8"), "--model", "rig"]);
    assert!(!run.status.success());
    assert!(stderr(&run).contains("L1ddot_mps2"), "{}", stderr(&run));
}

#[test]
fn two_plans_in_one_directory_keep_their_own_reports() {
    let dir = tempfile::tempdir().expect("tempdir");
    for d in ["descent", "ascent"] {
        let csv = dir.path().join(format!("{d}.csv"));
        let run = tetherlab(&[
            "plan",
            "--model",
            "rig",
            "--direction",
            d,
            "--tf-orbits",
            "1.0",
            "--out",
            csv.to_str().expect("utf8"),
        ]);
        assert!(run.status.success(), "{}", stderr(&run));
    }
    for d in ["descent", "ascent"] {
        let json: serde_json::Value =
            serde_json::from_str(&std::fs::read_to_string(dir.path().join(format!("{d}.json"))).expect("report"))
                .expect("json");
        assert_eq!(json["request"]["direction"], d, "{d}.json is {d}'s report");
    }
    assert!(!dir.path().join("profile.json").exists());
}
