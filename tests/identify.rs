//! Issue 14 section 1: `tetherlab identify` on dry-runs of a simulated rig
//! whose physics differs from the model the runs predict with: drag c x2,
//! inclination +0.5 deg, and a clamp that releases the tethers at 0.03 rad.
//! The fit must recover c within 10 % and phi within 0.1 deg (the issue's
//! target), and its params.toml must be accepted by simulate, plan and dry-run.

mod common;

use std::path::{Path, PathBuf};

use tetherlab::dynamics::{ModelParams, RigParams};

fn perturbed(dir: &Path) -> (PathBuf, RigParams) {
    let base = RigParams::default();
    let mut p = base.clone();
    p.phi_deg += 0.5;
    // Twice the nominal drag c at the new inclination.
    let c = 2.0 * base.drag_per_s();
    p.damping_ratio = c / (2.0 * (p.g_mps2 * p.phi_deg.to_radians().sin() / p.l_m).sqrt());
    assert!((p.drag_per_s() - c).abs() < 1e-12);
    let path = dir.join("perturbed.toml");
    std::fs::write(&path, toml::to_string(&ModelParams::Rig(p.clone())).expect("toml")).expect("write");
    (path, p)
}

fn run_dir(o: &std::process::Output) -> PathBuf {
    let out = String::from_utf8_lossy(&o.stdout);
    assert!(o.status.success(), "{out}\n{}", String::from_utf8_lossy(&o.stderr));
    PathBuf::from(
        out.lines()
            .find_map(|l| l.strip_prefix("run directory: "))
            .expect("run directory"),
    )
}

#[test]
fn identify_recovers_drag_inclination_and_release_angles_from_dry_runs() {
    let tmp = tempfile::tempdir().expect("tmp");
    let (sim_params, truth) = perturbed(tmp.path());
    let model = tetherlab::dynamics::Model::new(&ModelParams::Rig(RigParams::default()));
    let ascent =
        tetherlab::check::reel_constant_speed(&model, tetherlab::profile::Direction::Ascent, 3.6).expect("feasible");
    let ascent_path = tmp.path().join("ascent.csv");
    tetherlab::profile::write_csv(
        std::io::BufWriter::new(std::fs::File::create(&ascent_path).expect("create")),
        &ascent,
        201,
    )
    .expect("write");
    let descent_path = common::descent(tmp.path(), 3.6);
    let release = [("0.03", "-0.03"), ("-0.02", "0.03")];
    let mut dirs = Vec::new();
    for (k, (profile, (a, b))) in [&descent_path, &ascent_path].iter().zip(release).enumerate() {
        let o = common::tetherlab(&[
            "dry-run",
            "--fast",
            "--profile",
            profile.to_str().expect("utf-8"),
            "--runs-dir",
            tmp.path().join("runs").to_str().expect("utf-8"),
            "--name",
            &format!("run{k}"),
            "--sim-params",
            sim_params.to_str().expect("utf-8"),
            "--sim-release-theta1-rad",
            a,
            "--sim-release-theta2-rad",
            b,
        ]);
        dirs.push(run_dir(&o));
    }
    let out = tmp.path().join("fit");
    let mut args = vec!["identify".to_string()];
    args.extend(dirs.iter().map(|d| d.display().to_string()));
    args.extend(["--out".into(), out.display().to_string()]);
    let o = common::tetherlab(&args.iter().map(String::as_str).collect::<Vec<_>>());
    let text = String::from_utf8_lossy(&o.stdout).to_string();
    assert!(o.status.success(), "{text}\n{}", String::from_utf8_lossy(&o.stderr));
    let fit: serde_json::Value =
        serde_json::from_str(&std::fs::read_to_string(out.join("identify.json")).expect("json")).expect("JSON");
    let c = fit["c_per_s"][0].as_f64().expect("c");
    let phi = fit["phi_deg"][0].as_f64().expect("phi");
    let c_true = truth.drag_per_s();
    assert!((c / c_true - 1.0).abs() < 0.10, "c = {c}, true {c_true}\n{text}");
    assert!(
        (phi - truth.phi_deg).abs() < 0.1,
        "phi = {phi}, true {}\n{text}",
        truth.phi_deg
    );
    for (k, (a, b)) in release.iter().enumerate() {
        for (j, want) in [a, b].iter().enumerate() {
            let got = fit["release_rad"][k][j][0].as_f64().expect("angle");
            let want: f64 = want.parse().expect("number");
            assert!(
                (got - want).abs() < 3e-3,
                "run {k} angle {j}: {got} against {want}\n{text}"
            );
        }
    }
    let (before, after) = (
        fit["rms_before_rad"].as_f64().expect("rms"),
        fit["rms_after_rad"].as_f64().expect("rms"),
    );
    assert!(after < 0.1 * before && after < 1e-3, "residual {before} -> {after}");
    // The uncertainties are honest: the truth within 5 sigma (and sigma > 0).
    let sc = fit["c_per_s"][1].as_f64().expect("sigma");
    assert!(
        sc > 0.0 && (c - c_true).abs() < 5.0 * sc + 1e-3 * c_true,
        "c {c} ± {sc}, true {c_true}"
    );

    // The fitted model is a --params file for simulate, plan and dry-run.
    let params = out.join("params.toml");
    let p = params.to_str().expect("utf-8");
    for cmd in [
        vec![
            "simulate",
            "--model",
            "rig",
            "--params",
            p,
            "--profile",
            "constant",
            "--direction",
            "descent",
            "--tf-orbits",
            "0.6",
            "--out",
            tmp.path().join("sim").to_str().expect("utf-8"),
        ],
        vec![
            "plan",
            "--model",
            "rig",
            "--params",
            p,
            "--direction",
            "descent",
            "--tf-orbits",
            "0.6",
            "--out",
            tmp.path().join("plan.csv").to_str().expect("utf-8"),
        ],
    ] {
        let o = common::tetherlab(&cmd);
        assert!(o.status.success(), "{cmd:?}: {}", String::from_utf8_lossy(&o.stderr));
    }
    let o = common::tetherlab(&[
        "dry-run",
        "--fast",
        "--profile",
        descent_path.to_str().expect("utf-8"),
        "--params",
        p,
        "--runs-dir",
        tmp.path().join("runs").to_str().expect("utf-8"),
        "--name",
        "with-fit",
        "--sim-params",
        sim_params.to_str().expect("utf-8"),
    ]);
    let dir = run_dir(&o);
    let s: serde_json::Value =
        serde_json::from_str(&std::fs::read_to_string(dir.join("summary.json")).expect("summary")).expect("JSON");
    // Predicting with the identified model, the truth follows the model again.
    let rms = [0, 1].map(|j| s["truth"]["rms_truth_minus_model_rad"][j].as_f64().expect("rms"));
    assert!(
        rms.iter().all(|r| *r < 1e-3),
        "truth against the identified model: {rms:?}"
    );
    eprintln!("identify: {text}truth against the identified model {rms:?} rad");
}
