//! Issue 22, item 3: `identify`'s intervals cover the truth as often as they
//! claim. Over simulated rigs with drawn inclination, friction and release
//! angles (two `--fast` dry-runs each, a descent and an ascent of 0.8
//! orbits), the fraction of fits whose 1-sigma interval holds the truth must
//! be 55-80 % (68 % claimed) and of the 1.96-sigma interval at least 88 %
//! (95 % claimed), for c, phi and the release angles. About 10 minutes for
//! the default 50 fits, so it is a CI step of its own:
//! `cargo test --release --test identify_coverage -- --ignored --nocapture`.
//! `IDENTIFY_COVERAGE_FITS` sets the count; `IDENTIFY_COVERAGE_DIR` keeps
//! the runs and `coverage.csv` (one row per fit and quantity: truth,
//! estimate and each method's sigma) there.

mod common;

use std::path::{Path, PathBuf};

use rand::rngs::Xoshiro256PlusPlus;
use rand::{RngExt, SeedableRng};
use tetherlab::dynamics::{ModelParams, RigParams};

fn s(p: &Path) -> &str {
    p.to_str().expect("utf-8")
}

/// One fit: truth and estimate of `[c, phi, 4 release angles]`, and each
/// method's sigmas `(name, [6])`.
struct Fit {
    truth: [f64; 6],
    estimate: [f64; 6],
    sigmas: Vec<(String, Vec<f64>)>,
}

fn one_fit(dir: &Path, k: usize, rng: &mut Xoshiro256PlusPlus, profiles: &[PathBuf; 2]) -> Fit {
    let mut truth = RigParams::default();
    truth.phi_deg += rng.random_range(-0.5..0.5);
    truth.damping_ratio *= rng.random_range(0.5f64.ln()..2f64.ln()).exp();
    let release: Vec<f64> = (0..4).map(|_| rng.random_range(-0.04..0.04)).collect();
    let params = dir.join(format!("rig{k}.toml"));
    std::fs::write(
        &params,
        toml::to_string(&ModelParams::Rig(truth.clone())).expect("toml"),
    )
    .expect("write");
    let mut runs = Vec::new();
    for (r, profile) in profiles.iter().enumerate() {
        // A kept directory's runs of this fit are used again (the draws are seeded).
        let name = format!("fit{k}-run{r}");
        let kept = std::fs::read_dir(dir.join("runs")).ok().and_then(|d| {
            d.flatten()
                .map(|e| e.path())
                .find(|p| p.to_str().is_some_and(|s| s.ends_with(&format!("-{name}"))))
        });
        if let Some(p) = kept {
            runs.push(p);
            continue;
        }
        let o = common::tetherlab(&[
            "dry-run",
            "--fast",
            "--profile",
            s(profile),
            "--runs-dir",
            s(&dir.join("runs")),
            "--name",
            &name,
            "--sim-params",
            s(&params),
            "--sim-release-theta1-rad",
            &release[2 * r].to_string(),
            "--sim-release-theta2-rad",
            &release[2 * r + 1].to_string(),
        ]);
        assert!(o.status.success(), "{}", String::from_utf8_lossy(&o.stderr));
        runs.push(common::run_dir(&o));
    }
    let out = dir.join(format!("fit{k}"));
    let o = common::tetherlab(&["identify", s(&runs[0]), s(&runs[1]), "--out", s(&out)]);
    assert!(o.status.success(), "{}", String::from_utf8_lossy(&o.stderr));
    let j: serde_json::Value =
        serde_json::from_str(&std::fs::read_to_string(out.join("identify.json")).expect("json")).expect("JSON");
    let f = |v: &serde_json::Value| v.as_f64().expect("a number");
    let rel = &j["release_rad"];
    // Column 0 of each `[value, sigma]` pair is the estimate, column 1 its sigma.
    let column = |i: usize| {
        [
            f(&j["c_per_s"][i]),
            f(&j["phi_deg"][i]),
            f(&rel[0][0][i]),
            f(&rel[0][1][i]),
            f(&rel[1][0][i]),
            f(&rel[1][1][i]),
        ]
    };
    let estimate = column(0);
    let sigmas = vec![("reported".to_string(), column(1).to_vec())];
    Fit {
        truth: [
            truth.drag_per_s(),
            truth.phi_deg,
            release[0],
            release[1],
            release[2],
            release[3],
        ],
        estimate,
        sigmas,
    }
}

/// Fraction of `fits` whose `k`-sigma interval by `method` holds the truth,
/// over the quantities `which`.
fn coverage(fits: &[Fit], method: &str, which: &[usize], k: f64) -> f64 {
    let mut hit = 0;
    let mut n = 0;
    for fit in fits {
        let sigma = &fit.sigmas.iter().find(|s| s.0 == method).expect("method").1;
        for &i in which {
            n += 1;
            if (fit.estimate[i] - fit.truth[i]).abs() <= k * sigma[i] {
                hit += 1;
            }
        }
    }
    hit as f64 / n as f64
}

#[test]
#[ignore = "a long acceptance run: `cargo test --release --test identify_coverage -- --ignored --nocapture`"]
fn identify_intervals_cover_the_truth_as_often_as_they_claim() {
    let n: usize = std::env::var("IDENTIFY_COVERAGE_FITS").map_or(50, |v| v.parse().expect("a count"));
    let tmp = tempfile::tempdir().expect("tmp");
    let dir = std::env::var("IDENTIFY_COVERAGE_DIR").map_or_else(|_| tmp.path().to_path_buf(), PathBuf::from);
    std::fs::create_dir_all(&dir).expect("dir");
    let profiles = ["descent", "ascent"].map(|d| {
        let p = dir.join(format!("{d}.csv"));
        let o = common::tetherlab(&[
            "plan",
            "--model",
            "rig",
            "--direction",
            d,
            "--tf-orbits",
            "0.8",
            "--terminal",
            "all",
            "--out",
            s(&p),
        ]);
        assert!(o.status.success(), "{}", String::from_utf8_lossy(&o.stderr));
        p
    });
    let mut rng = Xoshiro256PlusPlus::seed_from_u64(22);
    let fits: Vec<Fit> = (0..n).map(|k| one_fit(&dir, k, &mut rng, &profiles)).collect();
    let mut w = csv::Writer::from_path(dir.join("coverage.csv")).expect("csv");
    w.write_record(["fit", "quantity", "truth", "estimate", "method", "sigma"])
        .expect("row");
    let names = [
        "c_per_s",
        "phi_deg",
        "run0_th1_rad",
        "run0_th2_rad",
        "run1_th1_rad",
        "run1_th2_rad",
    ];
    for (k, fit) in fits.iter().enumerate() {
        for (i, name) in names.iter().enumerate() {
            for (m, sig) in &fit.sigmas {
                let row = [
                    k.to_string(),
                    (*name).into(),
                    fit.truth[i].to_string(),
                    fit.estimate[i].to_string(),
                    m.clone(),
                    sig[i].to_string(),
                ];
                w.write_record(&row).expect("row");
            }
        }
    }
    w.flush().expect("flush");
    let groups: [(&str, &[usize]); 3] = [("c", &[0]), ("phi", &[1]), ("release angles", &[2, 3, 4, 5])];
    for (m, _) in &fits[0].sigmas {
        for (g, which) in groups {
            eprintln!(
                "{m:>12} {g:>15}: 68 % interval covers {:5.1} %, 95 % interval {:5.1} %",
                100.0 * coverage(&fits, m, which, 1.0),
                100.0 * coverage(&fits, m, which, 1.96)
            );
        }
    }
    // c and phi come from the frames with both tethers at least 6 cm long:
    // fitted on every frame, phi's intervals held the truth in 38 % / 74 %
    // (the end positions' tracking bias); now 58 % / 88 % on seed 1.
    for (g, which) in groups {
        let (c68, c95) = (
            coverage(&fits, "reported", which, 1.0),
            coverage(&fits, "reported", which, 1.96),
        );
        assert!((0.55..=0.80).contains(&c68), "{g}: the 68 % interval covers {c68}");
        assert!(c95 >= 0.88, "{g}: the 95 % interval covers {c95}");
    }
}
