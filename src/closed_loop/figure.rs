//! The realised reel profile of a closed-loop run against its original
//! plan, from the run directory: `profile.csv` (the plan), `motion.csv`
//! (the reel as it moved, every step; `telemetry.csv` for an older run) and `replans.jsonl` (the cuts of the re-plans in
//! force). `tetherlab replay RUN_DIR` draws it as `profile.png`.

use std::path::Path;

use anyhow::Context;

use crate::plot::{plot_panels, Dash, Series};
use crate::profile::{Profile, SampledProfile};

/// Draws `png` from the run in `dir` if it ran closed loop (has
/// `replans.jsonl`), with `angles` (the replayed th1, th2) in the angle
/// panels; returns the number of re-plans in force, or `None` for an
/// open-loop run.
pub fn draw_realised(
    dir: &Path,
    l_m: f64,
    orbit_period_s: f64,
    angles: Series,
    png: &Path,
) -> anyhow::Result<Option<usize>> {
    let replans = dir.join("replans.jsonl");
    if !replans.exists() {
        return Ok(None);
    }
    let plan = SampledProfile::from_csv_path(&dir.join("profile.csv"), l_m)?;
    let text = std::fs::read_to_string(&replans).with_context(|| format!("cannot read {}", replans.display()))?;
    let mut cuts = Vec::new();
    for (k, line) in text.lines().enumerate() {
        let v: serde_json::Value = serde_json::from_str(line)
            .with_context(|| format!("{}:{}: expected one JSON re-plan record", replans.display(), k + 1))?;
        if v["outcome"] == "accepted" {
            let cut = v["cut_s"]
                .as_f64()
                .with_context(|| format!("{}:{}: field `cut_s`: expected a number", replans.display(), k + 1))?;
            cuts.push(cut);
        }
    }
    let tf = plan.duration_s();
    let (label, points) = match realised_l1(dir, tf)? {
        Some(p) => ("realised (motion.csv, every step)", p),
        None => ("realised (reel telemetry)", telemetry_l1(dir, tf)?),
    };
    let mut realised = Series {
        label: label.into(),
        dash: Some(Dash::Solid),
        ..Series::default()
    };
    for (t, l1) in points {
        realised.t_orbits.push(t / orbit_period_s);
        realised.l1_over_l.push(l1 / l_m);
        realised.theta1_deg.push(f64::NAN);
        realised.theta2_deg.push(f64::NAN);
    }
    let original = Series::l1_of("original plan", &plan, l_m, orbit_period_s, Dash::Dashed);
    let title = format!(
        "closed loop: realised reel profile against the original plan ({} re-plans in force)",
        cuts.len()
    );
    plot_panels(png, &title, &[original, realised, angles])?;
    Ok(Some(cuts.len()))
}

/// `(run time [s], L1 [m])` of the reel as the MCU moved it, every 5 ms
/// from 0.2 s before the transit to 0.5 s after it, from `motion.csv`;
/// `None` for a run recorded before it existed.
fn realised_l1(dir: &Path, tf: f64) -> anyhow::Result<Option<Vec<(f64, f64)>>> {
    let path = dir.join("motion.csv");
    if !path.exists() {
        return Ok(None);
    }
    let e = crate::daemon::executed::Executed::read(&path)?;
    let (from, to) = (-0.2, tf + 0.5);
    let p = e
        .reel_profile(from, to, 5e-3)
        .with_context(|| format!("{}: no reel steps with a known position", path.display()))?;
    Ok(Some(
        p.knot_times_s().iter().map(|&t| (t + from, p.at(t).l1_m)).collect(),
    ))
}

/// The same from `telemetry.csv` (every 20 ms), for a run without `motion.csv`.
fn telemetry_l1(dir: &Path, tf: f64) -> anyhow::Result<Vec<(f64, f64)>> {
    let tel_path = dir.join("telemetry.csv");
    let mut rd = csv::Reader::from_path(&tel_path).with_context(|| format!("cannot read {}", tel_path.display()))?;
    let headers = rd.headers()?.clone();
    let col = |name: &str| {
        headers
            .iter()
            .position(|h| h == name)
            .with_context(|| format!("{}: no column `{name}`", tel_path.display()))
    };
    let (ct, cl) = (col("t_s")?, col("L1_m")?);
    let mut out = Vec::new();
    for (k, r) in rd.records().enumerate() {
        let r = r.with_context(|| format!("{}: row {}", tel_path.display(), k + 2))?;
        let num = |c: usize| -> anyhow::Result<f64> {
            r.get(c).and_then(|x| x.parse().ok()).with_context(|| {
                format!(
                    "{}: row {}: expected a number in column {}",
                    tel_path.display(),
                    k + 2,
                    c + 1
                )
            })
        };
        let t = num(ct)?;
        if (-0.2..=tf + 0.5).contains(&t) {
            out.push((t, num(cl)?));
        }
    }
    Ok(out)
}
