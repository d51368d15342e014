//! `tetherlab reproduce --rig sim`: the paper's twelve cases planned,
//! simulated on the rig model, and dry-run on the simulated rig; the figures
//! put the simulation against the measured (camera) curves, as Figs 7-10 do,
//! and the table has the shape of Table 1 with both.

use std::fmt::Write as _;
use std::io::BufWriter;
use std::path::{Path, PathBuf};

use anyhow::Context;

use tetherlab::dynamics::{Model, ModelParams};
use tetherlab::plan::write_profile_csv;
use tetherlab::plot::{plot_panels, Series};
use tetherlab::profile::Direction;
use tetherlab::reproduce::{run_case, Metrics, PAPER_TF_ORBITS};

use super::run::{dry_run_once, DryRunArgs, Mcu, SimFaults};

/// Runs the campaign into `out`; `fast`: on virtual time.
pub fn run(out: &Path, fast: bool) -> anyhow::Result<()> {
    let params = ModelParams::preset("rig-paper").context("preset")?;
    let model = Model::new(&params);
    let period = model.orbit_period_s();
    let profiles = out.join("profiles");
    std::fs::create_dir_all(&profiles).with_context(|| format!("cannot create {}", profiles.display()))?;
    let mut csv = String::from(
        "direction,tf_orbits,profile,sim_theta1_tf_rad,sim_theta2_tf_rad,sim_residual_theta1_rad,sim_residual_theta2_rad,\
         exp_theta1_tf_rad,exp_theta2_tf_rad,exp_residual_theta1_rad,exp_residual_theta2_rad,\
         camera_vs_truth_rms_theta1_rad,camera_vs_truth_rms_theta2_rad,truth_vs_model_rms_theta1_rad,truth_vs_model_rms_theta2_rad,reel_max_error_steps,speedup,release_error_ms,status,run_dir\n",
    );
    let mut md = String::from(
        "# Table 1 (rig): simulation and experiment on the simulated rig\n\n\
         θ at arrival and the largest |θ| over the 2 orbits after it, in degrees; \"exp\" is the camera \
         measurement after zero-phase filtering.\n\n\
         A run that did not complete says so in the last column, and its \"exp\" cells are left empty.\n\n\
         | direction | tf [orbits] | profile | θ1(tf) sim | θ1(tf) exp | θ2(tf) sim | θ2(tf) exp | max\\|θ1\\| sim | max\\|θ1\\| exp | max\\|θ2\\| sim | max\\|θ2\\| exp | camera−truth RMS [mrad] | truth−model RMS [mrad] | run |\n\
         |---|---|---|---|---|---|---|---|---|---|---|---|---|---|\n",
    );
    let mut failed = Vec::new();
    for direction in [Direction::Descent, Direction::Ascent] {
        for tf in PAPER_TF_ORBITS {
            let case = run_case(&model, direction, tf).with_context(|| format!("rig {direction:?} tf = {tf}"))?;
            let dir = format!("{direction:?}").to_lowercase();
            let mut series = Vec::new();
            for (label, traj) in [("constant", &case.constant), ("optimal", &case.optimal)] {
                let name = format!("{dir}-tf{tf:.1}-{label}");
                let path = profiles.join(format!("{name}.csv"));
                let file = std::fs::File::create(&path).with_context(|| format!("cannot create {}", path.display()))?;
                write_profile_csv(BufWriter::new(file), traj)?;
                let args = DryRunArgs {
                    config: None,
                    profile: path.clone(),
                    params: None,
                    fast,
                    time_scale: 8.0,
                    name: name.clone(),
                    runs_dir: out.join("runs"),
                    mcu: Mcu::Sim,
                    qemu_firmware: PathBuf::new(),
                    faults: SimFaults::default(),
                    closed_loop: false,
                };
                let o = dry_run_once(&args, false).with_context(|| format!("dry-run of {}", path.display()))?;
                let s = &o.summary;
                if !o.completed() {
                    failed.push(format!("{name}: {}", s.reason.as_deref().unwrap_or("aborted")));
                }
                let m = Metrics::of(traj);
                // An aborted run's figures are partial: none enter the table.
                let done = o.completed();
                let opt = |v: Option<f64>| v.filter(|_| done).map_or(String::new(), |v| v.to_string());
                let deg = |v: Option<f64>| {
                    v.filter(|_| done)
                        .map_or("--".into(), |v| format!("{:.3}", v.to_degrees()))
                };
                let truth = s.truth.as_ref().map(|t| t.rms_filtered_rad).filter(|_| done);
                let fidelity = s.truth.as_ref().map(|t| t.rms_truth_minus_model_rad).filter(|_| done);
                let status = match &s.abort {
                    None => s.status.to_string(),
                    Some(why) => format!("aborted: {why}"),
                };
                writeln!(
                    csv,
                    "{dir},{tf},{label},{},{},{},{},{},{},{},{},{},{},{},{},{},{},{},\"{}\",{}",
                    m.theta1_tf_rad,
                    m.theta2_tf_rad,
                    m.residual_theta1_rad,
                    m.residual_theta2_rad,
                    opt(s.theta_tf_rad[0]),
                    opt(s.theta_tf_rad[1]),
                    opt(s.residual_amplitude_rad[0]),
                    opt(s.residual_amplitude_rad[1]),
                    opt(truth.map(|t| t[0])),
                    opt(truth.map(|t| t[1])),
                    opt(fidelity.map(|t| t[0])),
                    opt(fidelity.map(|t| t[1])),
                    opt(s.reel.max_error_steps),
                    opt(s.timing.speedup),
                    opt(s.timing.release_error_ms),
                    status.replace('"', "\"\""),
                    o.dir.display()
                )?;
                writeln!(
                    md,
                    "| {dir} | {tf} | {label} | {:.3} | {} | {:.3} | {} | {:.3} | {} | {:.3} | {} | {} | {} | {status} |",
                    m.theta1_tf_rad.to_degrees(),
                    deg(s.theta_tf_rad[0]),
                    m.theta2_tf_rad.to_degrees(),
                    deg(s.theta_tf_rad[1]),
                    m.residual_theta1_rad.to_degrees(),
                    deg(s.residual_amplitude_rad[0]),
                    m.residual_theta2_rad.to_degrees(),
                    deg(s.residual_amplitude_rad[1]),
                    truth.map_or("--".into(), |t| format!("{:.2} / {:.2}", 1e3 * t[0], 1e3 * t[1])),
                    fidelity.map_or("--".into(), |t| format!("{:.2} / {:.2}", 1e3 * t[0], 1e3 * t[1]))
                )?;
                series.push(Series::from_trajectory(
                    &format!("{label}: simulation"),
                    traj,
                    model.l_m,
                    period,
                ));
                let end_s = traj.samples.last().map_or(0.0, |x| x.t_s);
                series.push(measured(&o.dir, &format!("{label}: experiment"), &model, end_s)?);
                eprintln!(
                    "{name}: {status} in {:.1} s ({}x real time), clamp release {} ms from its schedule, {}",
                    s.timing.wall_time_s,
                    s.timing.speedup.map_or("--".into(), |x| format!("{x:.1}")),
                    s.timing.release_error_ms.map_or("--".into(), |e| format!("{e:+.3}")),
                    o.dir.display()
                );
            }
            let png = out.join(format!("rig_{dir}_tf{tf:.1}_sim_vs_exp.png"));
            plot_panels(
                &png,
                &format!("rig, {dir}, tf = {tf} orbits: simulation and experiment (simulated rig)"),
                &series,
            )?;
        }
    }
    std::fs::write(out.join("table1_rig.csv"), csv).context("cannot write table1_rig.csv")?;
    std::fs::write(out.join("table1_rig.md"), md).context("cannot write table1_rig.md")?;
    println!(
        "wrote {0}/table1_rig.md, table1_rig.csv, one figure per case and the 12 run directories under {0}/runs",
        out.display()
    );
    anyhow::ensure!(
        failed.is_empty(),
        "some dry-runs did not complete:\n  {}",
        failed.join("\n  ")
    );
    Ok(())
}

/// The camera's zero-phase angles of a run (from its final `tracking.csv`), L1 as commanded.
/// The camera's angles of a run, over the simulation's span (`end_s` after
/// the transit start), so that both are drawn over the same time.
fn measured(run: &Path, label: &str, model: &Model, end_s: f64) -> anyhow::Result<Series> {
    let period = model.orbit_period_s();
    let path = run.join("tracking.csv");
    let mut rdr = csv::Reader::from_path(&path).with_context(|| format!("cannot read {}", path.display()))?;
    let h = rdr.headers()?.clone();
    let col = |n: &str| {
        h.iter()
            .position(|x| x == n)
            .with_context(|| format!("{}: no column {n}", path.display()))
    };
    let (it, i1, i2) = (col("t_s")?, col("theta1_rad")?, col("theta2_rad")?);
    let mut s = Series {
        label: label.into(),
        ..Series::default()
    };
    for rec in rdr.records() {
        let rec = rec?;
        let num = |i: usize| rec.get(i).and_then(|v| v.parse::<f64>().ok());
        // The camera measures angles only (its gaps stay gaps); L1 is the model's.
        if let Some(t) = num(it).filter(|t| (0.0..=end_s).contains(t)) {
            s.t_orbits.push(t / period);
            s.l1_over_l.push(f64::NAN);
            s.theta1_deg.push(num(i1).map_or(f64::NAN, f64::to_degrees));
            s.theta2_deg.push(num(i2).map_or(f64::NAN, f64::to_degrees));
        }
    }
    Ok(s)
}
