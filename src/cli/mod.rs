//! Subcommands and the model/parameter selection they share.

mod calibrate;
mod calibrate_board;
mod calibration_doc;
mod campaign;
mod conformance;
mod doctor;
mod identify;
mod monitor;
mod plan;
mod replay;
mod reproduce;
mod reproduce_sim;
mod run;
mod serve;
mod simulate;

use std::path::{Path, PathBuf};

use anyhow::{bail, Context};
use clap::{Parser, Subcommand};

use tetherlab::dynamics::{linear, ModelKind, ModelParams};

/// Planner, simulator and controller for the tethered-satellite climber rig.
#[derive(Debug, Parser)]
#[command(name = "tetherlab", version, about)]
pub struct Cli {
    #[command(subcommand)]
    command: Command,
}

#[derive(Debug, Subcommand)]
enum Command {
    /// Simulate a climber transit on the orbit or rig model.
    Simulate(simulate::SimulateArgs),
    /// Plan an optimal climber transit (the paper's TPBVP).
    Plan(plan::PlanArgs),
    /// Check a profile against the reel's limits and the tension bounds.
    CheckProfile(plan::CheckArgs),
    /// Plan and simulate the paper's 12 cases: Table 1 and the figure set.
    Reproduce(reproduce::ReproduceArgs),
    /// Calibrate the camera, the table homography or the marker colours.
    Calibrate(calibrate::CalibrateArgs),
    /// Track the markers of a camera recording into th1, th2 time series.
    Replay(replay::ReplayArgs),
    /// Run an experiment on the rig: spin-up, release, transit, observation, stop.
    Run(run::RunArgs),
    /// The same experiment on the simulated rig (tetherlab-sim on a pty, synthetic camera).
    DryRun(Box<run::DryRunArgs>),
    /// First contact with a motion controller: what it is, its clock, the config against it, clamp, inputs, jog.
    Doctor(doctor::DoctorArgs),
    /// Check a motion controller against the wire protocol, one line per check.
    Conformance(conformance::ConformanceArgs),
    /// Fit the rig model (drag, inclination, release angles) to recorded runs.
    Identify(identify::IdentifyArgs),
    /// Monte Carlo over the simulated rig: constant speed, open loop, open loop on the identified model, closed loop.
    Campaign(campaign::CampaignArgs),
    /// Browse past runs and campaigns in a web page (read-only).
    Serve(serve::ServeArgs),
    /// Print the table inclination that emulates the orbit (eq. 47).
    Inclination {
        /// Rig parameter file (TOML, `model = "rig"`); default: the paper's rig.
        #[arg(long)]
        params: Option<PathBuf>,
        /// Print one JSON object instead.
        #[arg(long)]
        json: bool,
    },
}

impl Cli {
    /// Runs the chosen subcommand.
    pub fn run(self) -> anyhow::Result<()> {
        match self.command {
            Command::Simulate(args) => simulate::run(args),
            Command::Plan(args) => plan::run_plan(args),
            Command::CheckProfile(args) => plan::run_check(args),
            Command::Reproduce(args) => reproduce::run(args),
            Command::Replay(args) => replay::run(args),
            Command::Calibrate(args) => calibrate::run(args),
            Command::Run(args) => run::run(args),
            Command::DryRun(args) => run::dry_run(*args),
            Command::Conformance(args) => conformance::run(args),
            Command::Doctor(args) => doctor::run(args),
            Command::Identify(args) => identify::run(args),
            Command::Campaign(args) => campaign::run(args),
            Command::Serve(args) => serve::run(args),
            Command::Inclination { params, json } => inclination(params.as_deref(), json),
        }
    }
}

/// Resolves `--model` and `--params`: the file's `model` key must agree
/// with `--model` when both are given; without a file, the paper preset.
fn resolve_params(model: Option<ModelKind>, params: Option<&Path>) -> anyhow::Result<ModelParams> {
    let loaded = match params {
        Some(path) => Some(ModelParams::load(path)?),
        None => None,
    };
    let want = model;
    match (want, loaded) {
        (_, Some(p)) => {
            let kind = p.kind();
            if let Some(w) = want.filter(|&w| w != kind) {
                bail!(
                    "--model {} disagrees with {}, which has model = \"{}\"",
                    w.name(),
                    params.map(|p| p.display().to_string()).unwrap_or_default(),
                    kind.name()
                );
            }
            Ok(p)
        }
        (Some(ModelKind::Orbit), None) => Ok(ModelParams::preset("orbit-paper").context("preset")?),
        (Some(ModelKind::Rig), None) => Ok(ModelParams::preset("rig-paper").context("preset")?),
        (None, None) => bail!("give --model orbit|rig or --params FILE"),
    }
}

fn inclination(params: Option<&Path>, json: bool) -> anyhow::Result<()> {
    let p = match params {
        None => ModelParams::preset("rig-paper").context("preset")?,
        Some(path) => ModelParams::load(path)?,
    };
    let p = match p {
        ModelParams::Rig(p) => p,
        ModelParams::Orbit(_) => bail!(
            "{}: model = \"orbit\": inclination needs a rig parameter file (model = \"rig\")",
            params.map(|p| p.display().to_string()).unwrap_or_default()
        ),
    };
    let phi = linear::inclination_eq47_rad(&p);
    let alt = linear::inclination_coriolis_matched_rad(&p);
    if json {
        let v = serde_json::json!({
            "phi_eq47_deg": phi.to_degrees(),
            "sin_phi": phi.sin(),
            "phi_coriolis_matched_deg": alt.to_degrees(),
            "configured_phi_deg": p.phi_deg,
        });
        println!("{v}");
        return Ok(());
    }
    println!("phi_eq47_deg = {:.4}", phi.to_degrees());
    println!("sin_phi = {:.6}", phi.sin());
    println!("# eq. 47 matches the single-pendulum libration to the orbit's with Omega = omega;");
    println!(
        "# with Omega = omega cos(phi) (the Coriolis rate) instead: phi = {:.4} deg",
        alt.to_degrees()
    );
    println!("# configured phi_deg = {}", p.phi_deg);
    Ok(())
}
