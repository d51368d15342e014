//! `tetherlab reproduce`: the paper's Table 1 and figure set, in simulation.

use std::fmt::Write as _;
use std::path::PathBuf;

use anyhow::Context;
use clap::Args;

use tetherlab::csv_rows::{self, table::Table1Row};
use tetherlab::dynamics::{Model, ModelKind};
use tetherlab::plot::{plot_panels, Series};
use tetherlab::profile::Direction;
use tetherlab::reproduce::{run_case, Metrics, PAPER_TF_ORBITS};

use super::resolve_params;

#[derive(Debug, Args)]
pub struct ReproduceArgs {
    /// Model; default: both, the orbit and the rig.
    #[arg(long, value_enum)]
    model: Option<ModelKind>,
    /// Output directory.
    #[arg(long, default_value = "out/reproduce")]
    out: PathBuf,
    /// Also run every case on a rig: `sim` dry-runs them on the simulated rig
    /// (tetherlab-sim) and puts the camera measurement beside the simulation.
    #[arg(long, value_enum)]
    rig: Option<RigTarget>,
    /// With --rig sim: run at real time instead of on virtual time.
    #[arg(long)]
    real_time: bool,
    /// Print the table as one JSON object (`rows`: one object per table row) on stdout.
    #[arg(long)]
    json: bool,
}

/// Where `--rig` runs the cases.
#[derive(Debug, Clone, Copy, PartialEq, Eq, clap::ValueEnum)]
pub enum RigTarget {
    /// The simulated rig.
    Sim,
}

pub fn run(args: ReproduceArgs) -> anyhow::Result<()> {
    if args.rig == Some(RigTarget::Sim) {
        anyhow::ensure!(
            args.model.is_none_or(|m| m == ModelKind::Rig),
            "--rig sim runs the rig model: drop --model orbit"
        );
        super::reproduce_sim::run(&args.out, !args.real_time)?;
        return print_json(args.json, &args.out.join("table1_rig.csv"));
    }
    let models = match args.model {
        Some(m) => vec![m],
        None => vec![ModelKind::Orbit, ModelKind::Rig],
    };
    std::fs::create_dir_all(&args.out).with_context(|| format!("cannot create {}", args.out.display()))?;
    let mut csv = Vec::new();
    let mut md = String::from(
        "# Table 1 (simulation): terminal angles and residual libration over 2 orbits after arrival\n\n\
         | model | direction | tf [orbits] | profile | θ1(tf) [deg] | θ2(tf) [deg] | max \\|θ1\\| after [deg] | max \\|θ2\\| after [deg] | J |\n\
         |---|---|---|---|---|---|---|---|---|\n",
    );
    for m in models {
        let params = resolve_params(Some(m), None)?;
        let name = params.kind().name();
        let model = Model::new(&params);
        for direction in [Direction::Descent, Direction::Ascent] {
            for tf in PAPER_TF_ORBITS {
                let case =
                    run_case(&model, direction, tf).with_context(|| format!("{name} {direction:?} tf = {tf}"))?;
                let dir = format!("{direction:?}").to_lowercase();
                for (label, traj, j) in [
                    ("constant", &case.constant, f64::INFINITY),
                    ("optimal", &case.optimal, case.j_optimal),
                ] {
                    let m = Metrics::of(traj);
                    csv.push(Table1Row::of(name, &dir, tf, label, &m, j));
                    writeln!(
                        md,
                        "| {name} | {dir} | {tf} | {label} | {:.3} | {:.3} | {:.3} | {:.3} | {} |",
                        m.theta1_tf_rad.to_degrees(),
                        m.theta2_tf_rad.to_degrees(),
                        m.residual_theta1_rad.to_degrees(),
                        m.residual_theta2_rad.to_degrees(),
                        if j.is_finite() { format!("{j:.4}") } else { "inf".into() }
                    )?;
                }
                let period = model.orbit_period_s();
                let series = [
                    Series::from_trajectory("constant speed", &case.constant, model.l_m, period),
                    Series::from_trajectory("optimal", &case.optimal, model.l_m, period),
                ];
                let png = args.out.join(format!("{name}_{dir}_tf{tf:.1}.png"));
                plot_panels(
                    &png,
                    &format!("{name}, {dir}, tf = {tf} orbits (then 2 orbits parked)"),
                    &series,
                )?;
                eprintln!(
                    "{name} {dir} tf = {tf}: planned in {:.3} s, J = {:.5}",
                    case.plan_wall_s, case.j_optimal
                );
            }
        }
    }
    std::fs::write(args.out.join("table1.csv"), csv_rows::text(csv)?).context("cannot write table1.csv")?;
    std::fs::write(args.out.join("table1.md"), md).context("cannot write table1.md")?;
    if !args.json {
        println!(
            "wrote {}/table1.md, table1.csv and one figure per case",
            args.out.display()
        );
    }
    print_json(args.json, &args.out.join("table1.csv"))
}

/// With `--json`, the table just written as `{"table": path, "rows": [..]}`
/// (numbers as numbers, empty cells as null).
fn print_json(json: bool, table: &std::path::Path) -> anyhow::Result<()> {
    if !json {
        return Ok(());
    }
    let mut rdr = csv::Reader::from_path(table).with_context(|| format!("cannot read {}", table.display()))?;
    let header = rdr.headers()?.clone();
    let mut rows = Vec::new();
    for rec in rdr.records() {
        let rec = rec?;
        let row: serde_json::Map<String, serde_json::Value> = header
            .iter()
            .zip(rec.iter())
            .map(|(k, v)| {
                let value = match v.parse::<f64>() {
                    Ok(x) if x.is_finite() => serde_json::json!(x),
                    _ if v.is_empty() => serde_json::Value::Null,
                    _ => serde_json::json!(v),
                };
                (k.to_string(), value)
            })
            .collect();
        rows.push(serde_json::Value::Object(row));
    }
    println!(
        "{}",
        serde_json::json!({ "table": table.display().to_string(), "rows": rows })
    );
    Ok(())
}
