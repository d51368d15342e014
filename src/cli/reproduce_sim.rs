//! `tetherlab reproduce --rig sim`: the paper's twelve cases planned,
//! simulated on the rig model, and dry-run on the simulated rig; the figures
//! put the simulation against the measured (camera) curves, as Figs 7-10 do,
//! and the table has the shape of Table 1 with both.

use std::fmt::Write as _;
use std::io::BufWriter;
use std::path::{Path, PathBuf};

use anyhow::Context;

use tetherlab::csv_rows::{self, table::Table1RigRow};
use tetherlab::daemon::summary::Summary;
use tetherlab::daemon::RunOutcome;
use tetherlab::dynamics::{Model, ModelParams};
use tetherlab::plan::write_profile_csv;
use tetherlab::plot::{plot_panels, Series};
use tetherlab::profile::Direction;
use tetherlab::reproduce::{run_case, Metrics, PAPER_TF_ORBITS};
use tetherlab::simulate::Trajectory;

use super::run::{dry_run_once, DryRunArgs, Mcu, SimFaults};

/// Runs the campaign into `out`; `fast`: on virtual time.
pub fn run(out: &Path, fast: bool) -> anyhow::Result<()> {
    let params = ModelParams::preset("rig-paper").context("preset")?;
    let model = Model::new(&params);
    let profiles = out.join("profiles");
    std::fs::create_dir_all(&profiles).with_context(|| format!("cannot create {}", profiles.display()))?;
    let setup = Setup {
        period: model.orbit_period_s(),
        model,
        out,
        profiles,
        fast,
    };
    let mut table = Table1::new();
    for direction in [Direction::Descent, Direction::Ascent] {
        for tf in PAPER_TF_ORBITS {
            run_one_case(&setup, direction, tf, &mut table)?;
        }
    }
    std::fs::write(out.join("table1_rig.csv"), csv_rows::text(table.csv)?).context("cannot write table1_rig.csv")?;
    std::fs::write(out.join("table1_rig.md"), table.md).context("cannot write table1_rig.md")?;
    println!(
        "wrote {0}/table1_rig.md, table1_rig.csv, one figure per case and the 12 run directories under {0}/runs",
        out.display()
    );
    anyhow::ensure!(
        table.failed.is_empty(),
        "some dry-runs did not complete:\n  {}",
        table.failed.join("\n  ")
    );
    Ok(())
}

/// What every case shares: the rig model and where its files go.
struct Setup<'a> {
    model: Model,
    /// The model's orbit period (one table revolution) [s].
    period: f64,
    /// The campaign's directory (figures, tables, `runs/`).
    out: &'a Path,
    /// Where the planned profiles are written (`out/profiles`).
    profiles: PathBuf,
    /// Dry-runs on virtual time.
    fast: bool,
}

/// One case (a direction and a transit time `tf` [orbits]): its constant-speed
/// and optimal profiles planned, dry-run and entered in `table`, then its figure.
fn run_one_case(setup: &Setup, direction: Direction, tf: f64, table: &mut Table1) -> anyhow::Result<()> {
    let case = run_case(&setup.model, direction, tf).with_context(|| format!("rig {direction:?} tf = {tf}"))?;
    let dir = format!("{direction:?}").to_lowercase();
    let mut series = Vec::new();
    for (label, traj) in [("constant", &case.constant), ("optimal", &case.optimal)] {
        let name = format!("{dir}-tf{tf:.1}-{label}");
        let o = dry_run_profile(setup, &name, traj)?;
        let s = &o.summary;
        if !o.completed() {
            table
                .failed
                .push(format!("{name}: {}", s.reason.as_deref().unwrap_or("aborted")));
        }
        let status = status(s);
        let row = Row {
            dir: &dir,
            tf,
            label,
            sim: Metrics::of(traj),
            exp: &o,
            status: &status,
        };
        table.add(&row)?;
        series.push(Series::from_trajectory(
            &format!("{label}: simulation"),
            traj,
            setup.model.l_m,
            setup.period,
        ));
        let end_s = traj.samples.last().map_or(0.0, |x| x.t_s);
        series.push(measured(&o.dir, &format!("{label}: experiment"), &setup.model, end_s)?);
        eprintln!(
            "{name}: {status} in {:.1} s ({}x real time), clamp release {} ms from its schedule, {}",
            s.timing.wall_time_s,
            s.timing.speedup.map_or("--".into(), |x| format!("{x:.1}")),
            s.timing.release_error_ms.map_or("--".into(), |e| format!("{e:+.3}")),
            o.dir.display()
        );
    }
    let png = setup.out.join(format!("rig_{dir}_tf{tf:.1}_sim_vs_exp.png"));
    plot_panels(
        &png,
        &format!("rig, {dir}, tf = {tf} orbits: simulation and experiment (simulated rig)"),
        &series,
    )?;
    Ok(())
}

/// The run's status, or why it aborted.
fn status(s: &Summary) -> String {
    match &s.abort {
        None => s.status.to_string(),
        Some(why) => format!("{}: {why}", s.status),
    }
}

/// Writes `traj` as `profiles/<name>.csv` and dry-runs it (8x real time
/// with `fast`) into `runs/`.
fn dry_run_profile(setup: &Setup, name: &str, traj: &Trajectory) -> anyhow::Result<RunOutcome> {
    let path = setup.profiles.join(format!("{name}.csv"));
    let file = std::fs::File::create(&path).with_context(|| format!("cannot create {}", path.display()))?;
    write_profile_csv(BufWriter::new(file), traj)?;
    let args = DryRunArgs {
        config: None,
        profile: path.clone(),
        params: None,
        fast: setup.fast,
        time_scale: 8.0,
        name: name.to_string(),
        runs_dir: setup.out.join("runs"),
        mcu: Mcu::Sim,
        qemu_firmware: PathBuf::new(),
        faults: SimFaults::default(),
        closed_loop: false,
        start_timeout_s: tetherlab::daemon::START_TIMEOUT.as_secs_f64(),
        camera_recording: None,
        monitor: Default::default(),
    };
    dry_run_once(&args, false).with_context(|| format!("dry-run of {}", path.display()))
}

/// One row of Table 1: a profile's simulation and its dry-run.
struct Row<'a> {
    /// `descent` or `ascent`.
    dir: &'a str,
    /// Transit time [orbits].
    tf: f64,
    /// `constant` or `optimal`.
    label: &'a str,
    /// The simulation's figures.
    sim: Metrics,
    /// The dry-run (the camera's figures).
    exp: &'a RunOutcome,
    /// The run's status, or why it aborted.
    status: &'a str,
}

/// Table 1 (rig) as it fills: CSV and Markdown, and the runs that did not complete.
struct Table1 {
    csv: Vec<Table1RigRow>,
    md: String,
    failed: Vec<String>,
}

impl Table1 {
    /// The headers only.
    fn new() -> Self {
        let csv = Vec::new();
        let md = String::from(
            "# Table 1 (rig): simulation and experiment on the simulated rig\n\n\
             θ at arrival and the largest |θ| over the 2 orbits after it, in degrees; \"exp\" is the camera \
             measurement after zero-phase filtering.\n\n\
             A run that did not complete says so in the last column, and its \"exp\" cells are left empty.\n\n\
             | direction | tf [orbits] | profile | θ1(tf) sim | θ1(tf) exp | θ2(tf) sim | θ2(tf) exp | max\\|θ1\\| sim | max\\|θ1\\| exp | max\\|θ2\\| sim | max\\|θ2\\| exp | camera−truth RMS [mrad] | truth−model RMS [mrad] | run |\n\
             |---|---|---|---|---|---|---|---|---|---|---|---|---|---|\n",
        );
        Self {
            csv,
            md,
            failed: Vec::new(),
        }
    }

    /// Adds `r` to both tables.
    fn add(&mut self, r: &Row) -> std::fmt::Result {
        self.add_csv(r);
        self.add_md(r)
    }

    /// The CSV row, in radians; an aborted run's figures are partial, so its
    /// experiment cells stay empty.
    fn add_csv(&mut self, r: &Row) {
        let (m, s) = (&r.sim, &r.exp.summary);
        let done = r.exp.completed();
        let opt = |v: Option<f64>| v.filter(|_| done);
        let truth = s.truth.as_ref().map(|t| t.rms_filtered_rad).filter(|_| done);
        let fidelity = s.truth.as_ref().map(|t| t.rms_truth_minus_model_rad).filter(|_| done);
        self.csv.push(Table1RigRow {
            direction: r.dir.into(),
            tf_orbits: r.tf,
            profile: r.label.into(),
            sim_theta1_tf_rad: m.theta1_tf_rad,
            sim_theta2_tf_rad: m.theta2_tf_rad,
            sim_residual_theta1_rad: m.residual_theta1_rad,
            sim_residual_theta2_rad: m.residual_theta2_rad,
            exp_theta1_tf_rad: opt(s.theta_tf_rad[0]),
            exp_theta2_tf_rad: opt(s.theta_tf_rad[1]),
            exp_residual_theta1_rad: opt(s.residual_amplitude_rad[0]),
            exp_residual_theta2_rad: opt(s.residual_amplitude_rad[1]),
            camera_vs_truth_rms_theta1_rad: truth.map(|t| t[0]),
            camera_vs_truth_rms_theta2_rad: truth.map(|t| t[1]),
            truth_vs_model_rms_theta1_rad: fidelity.map(|t| t[0]),
            truth_vs_model_rms_theta2_rad: fidelity.map(|t| t[1]),
            reel_max_error_steps: opt(s.reel.max_error_steps),
            speedup: opt(s.timing.speedup),
            release_error_ms: opt(s.timing.release_error_ms),
            status: r.status.into(),
            run_dir: r.exp.dir.display().to_string(),
        });
    }

    /// The Markdown row, in degrees (RMS in mrad); an aborted run's
    /// experiment cells are `--`.
    fn add_md(&mut self, r: &Row) -> std::fmt::Result {
        let (m, s) = (&r.sim, &r.exp.summary);
        let done = r.exp.completed();
        let deg = |v: Option<f64>| {
            v.filter(|_| done)
                .map_or("--".into(), |v| format!("{:.3}", v.to_degrees()))
        };
        let mrad = |v: Option<[f64; 2]>| {
            v.filter(|_| done)
                .map_or("--".into(), |t| format!("{:.2} / {:.2}", 1e3 * t[0], 1e3 * t[1]))
        };
        writeln!(
            self.md,
            "| {} | {} | {} | {:.3} | {} | {:.3} | {} | {:.3} | {} | {:.3} | {} | {} | {} | {} |",
            r.dir,
            r.tf,
            r.label,
            m.theta1_tf_rad.to_degrees(),
            deg(s.theta_tf_rad[0]),
            m.theta2_tf_rad.to_degrees(),
            deg(s.theta_tf_rad[1]),
            m.residual_theta1_rad.to_degrees(),
            deg(s.residual_amplitude_rad[0]),
            m.residual_theta2_rad.to_degrees(),
            deg(s.residual_amplitude_rad[1]),
            mrad(s.truth.as_ref().map(|t| t.rms_filtered_rad)),
            mrad(s.truth.as_ref().map(|t| t.rms_truth_minus_model_rad)),
            r.status
        )
    }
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
