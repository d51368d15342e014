//! The realised reel profile of a closed-loop run against its original
//! plan, from the run directory: `profile.csv` (the plan), `telemetry.csv`
//! (the reel as it moved) and `replans.jsonl` (the cuts of the re-plans in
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
    let tf = plan.duration_s();
    let mut realised = Series {
        label: "realised (reel telemetry)".into(),
        dash: Some(Dash::Solid),
        ..Series::default()
    };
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
            realised.t_orbits.push(t / orbit_period_s);
            realised.l1_over_l.push(num(cl)? / l_m);
            realised.theta1_deg.push(f64::NAN);
            realised.theta2_deg.push(f64::NAN);
        }
    }
    let original = Series::l1_of("original plan", &plan, l_m, orbit_period_s, Dash::Dashed);
    let title = format!(
        "closed loop: realised reel profile against the original plan ({} re-plans in force)",
        cuts.len()
    );
    plot_panels(png, &title, &[original, realised, angles])?;
    Ok(Some(cuts.len()))
}
