//! `tetherlab plan` and `tetherlab check-profile`.

use std::fs::File;
use std::io::BufWriter;
use std::path::{Path, PathBuf};

use anyhow::{bail, Context};
use clap::Args;

use tetherlab::check::{check_profile, reel_constant_speed, Limits, Violation, CHECK_SAMPLES};
use tetherlab::daemon::Refused;
use tetherlab::dynamics::{Model, ModelKind, ModelParams};
use tetherlab::plan::{plan, write_profile_csv, Guess, Plan, PlanReport, PlanRequest, Terminal, TerminalState};
use tetherlab::plot::{plot_panels, Series};
use tetherlab::profile::{Direction, Profile, SampledProfile};
use tetherlab::simulate::{simulate, SimOptions, Trajectory};

use super::resolve_params;

#[derive(Debug, Args)]
pub struct PlanArgs {
    /// Model to plan on.
    #[arg(long, value_enum)]
    model: Option<ModelKind>,
    /// Parameter file (TOML); default: the paper preset of --model.
    #[arg(long)]
    params: Option<PathBuf>,
    /// Transit direction.
    #[arg(long, value_enum)]
    direction: Direction,
    /// Transit time in orbits (table revolutions on the rig).
    #[arg(long)]
    tf_orbits: f64,
    /// Which terminal conditions are hard.
    #[arg(long, value_enum, default_value = "paper")]
    terminal: Terminal,
    /// Weights w1,w2,w3,w4 on th1^2, th2^2, th1dot^2, th2dot^2 (SI at orbit scale).
    #[arg(long, value_delimiter = ',', default_values_t = PlanRequest::PAPER_WEIGHTS, allow_negative_numbers = true)]
    weights: Vec<f64>,
    /// Path constraint T(t) >= X [N] (the reel string can only pull).
    #[arg(long)]
    min_tension_n: Option<f64>,
    /// Initial guess.
    #[arg(long, value_enum, default_value = "cubic")]
    guess: Guess,
    /// SQP iteration limit per grid.
    #[arg(long, default_value_t = 60)]
    max_iterations: usize,
    /// Output profile CSV; its report goes beside it under the same name with
    /// `.json` (`descent.csv` -> `descent.json`), so one plan does not overwrite another's.
    #[arg(long)]
    out: PathBuf,
    /// Rows of the profile CSV (uniform in time, both ends included).
    #[arg(long, default_value_t = 1001)]
    rows: usize,
    /// Print the report (the `.json` beside the CSV) on stdout.
    #[arg(long)]
    json: bool,
    /// Draw L1/L, th1, th2 with the constant-speed transit overlaid (PNG beside the CSV).
    #[arg(long)]
    plot: bool,
    /// Plan on the orbit, then re-express the profile on the rig in t / T_orbit and L1 / L, as the paper did.
    #[arg(long, value_parser = ["rig"])]
    scale_to: Option<String>,
    /// Rig parameters for --scale-to (default: the paper's rig).
    #[arg(long)]
    rig_params: Option<PathBuf>,
}

#[derive(Debug, Args)]
pub struct CheckArgs {
    /// Profile CSV (t_s,L1_m[,L1dot_mps,L1ddot_mps2]).
    file: PathBuf,
    /// Model to check on.
    #[arg(long, value_enum)]
    model: Option<ModelKind>,
    /// Parameter file with the reel's limits; default: the paper preset.
    #[arg(long)]
    params: Option<PathBuf>,
    /// Margin at both tether ends [m]; default: e from the parameters.
    #[arg(long)]
    margin_m: Option<f64>,
    /// Override the minimum reel-string tension [N].
    #[arg(long)]
    min_tension_n: Option<f64>,
    /// Print the verdict as one JSON object on stdout (the exit code is the same).
    #[arg(long)]
    json: bool,
}

/// Plans a transit, checks it as check-profile and the daemon will, and
/// writes the profile CSV, its `.json` report (and `.png` with --plot).
pub fn run_plan(args: PlanArgs) -> anyhow::Result<()> {
    let params = resolve_params(args.model, args.params.as_deref())?;
    let model = Model::new(&params);
    let req = request(&args, &params, &model)?;
    let checked = plan_checked(&args, &params, &model, req)?;
    let traj = simulate(
        &checked.target,
        &checked.profile,
        &SimOptions {
            samples: args.rows,
            ..SimOptions::default()
        },
    )
    .context("re-simulating the plan failed")?;
    write_csv(&args.out, &traj)?;
    let report = report(&checked, &params, args.scale_to.is_some(), args.tf_orbits, &traj);
    let json = serde_json::to_string_pretty(&report)?;
    let json_path = args.out.with_extension("json");
    std::fs::write(&json_path, &json).with_context(|| format!("cannot write {}", json_path.display()))?;
    print_violations(&args.out, &report.violations);
    if args.plot {
        plot(&args, &checked, &traj)?;
    }
    if args.json {
        println!("{}", serde_json::to_string(&report)?);
    } else {
        println!(
            "J = {:.6} (terminal {:.6}, control {:.6}) on {} intervals, {} SQP iterations, KKT {:.1e}, {:.3} s",
            report.j,
            report.j_terminal,
            report.j_control,
            report.intervals,
            report.iterations,
            report.kkt_residual,
            report.wall_s
        );
        println!("wrote {} and {}", args.out.display(), json_path.display());
    }
    Ok(())
}

/// The planner's request from the arguments, once they are checked:
/// `--tf-orbits` (in orbits of `model`) becomes seconds.
fn request(args: &PlanArgs, params: &ModelParams, model: &Model) -> anyhow::Result<PlanRequest> {
    if !(args.tf_orbits > 0.0 && args.tf_orbits.is_finite()) {
        bail!("--tf-orbits must be > 0, got {}", args.tf_orbits);
    }
    if args.rows < 2 {
        bail!("--rows must be at least 2");
    }
    let weights: [f64; 4] = args
        .weights
        .clone()
        .try_into()
        .map_err(|_| anyhow::anyhow!("--weights takes exactly 4 numbers"))?;
    if args.scale_to.is_some() && !matches!(params, ModelParams::Orbit(_)) {
        bail!("--scale-to rig re-expresses an orbit plan: use it with --model orbit");
    }
    Ok(PlanRequest {
        terminal: args.terminal,
        weights,
        min_tension_n: args.min_tension_n,
        guess: args.guess,
        max_iterations: args.max_iterations,
        ..PlanRequest::new(args.direction, args.tf_orbits * model.orbit_period_s())
    })
}

/// A plan, the profile made of it and that profile's check.
struct Checked {
    plan: Plan,
    /// The request last solved (its tension bound perhaps raised).
    req: PlanRequest,
    /// The model the profile is for: the rig with --scale-to rig, else the planning model.
    target_params: ModelParams,
    target: Model,
    profile: SampledProfile,
    /// What the check found (empty: feasible).
    violations: Vec<Violation>,
}

/// Plans and checks the profile against the target's limits.
///
/// The planner holds T >= bound at its nodes; between them T can dip a
/// little below it. The plan must pass the same check as check-profile and
/// the daemon, so a dip is planned away: the bound is raised by twice the
/// dip and the plan solved again (a few times at most).
fn plan_checked(args: &PlanArgs, params: &ModelParams, model: &Model, mut req: PlanRequest) -> anyhow::Result<Checked> {
    let scale_to_rig = args.scale_to.is_some();
    let mut tightenings = 0;
    loop {
        let plan = plan(model, &req).context("planning failed")?;
        let (target_params, profile) = target_profile(args, params, model, &plan)?;
        let target = Model::new(&target_params);
        let mut limits = Limits::from_params(&target_params, None);
        if let Some(t) = args.min_tension_n {
            limits.min_tension_n = Some(t);
        }
        let (violations, _) =
            check_profile(&target, &profile, &limits, CHECK_SAMPLES).context("re-simulating the plan failed")?;
        let dip_n = tension_dip_n(&violations);
        match req.min_tension_n {
            Some(bound) if dip_n > 0.0 && !scale_to_rig && tightenings < 3 => {
                tightenings += 1;
                req.min_tension_n = Some(bound + 2.0 * dip_n);
                eprintln!(
                    "plan: T(t) dips {dip_n:.2e} N below {bound} N between the planner's nodes; planning again with a bound of {:.6} N",
                    bound + 2.0 * dip_n
                );
            }
            _ => {
                return Ok(Checked {
                    plan,
                    req,
                    target_params,
                    target,
                    profile,
                    violations,
                })
            }
        }
    }
}

/// The profile is written for the rig when --scale-to rig (time in orbits
/// and L1 in tether lengths kept), otherwise for the planning model.
fn target_profile(
    args: &PlanArgs,
    params: &ModelParams,
    model: &Model,
    plan: &Plan,
) -> anyhow::Result<(ModelParams, SampledProfile)> {
    if args.scale_to.is_none() {
        return Ok((params.clone(), plan.profile()));
    }
    let rig_params = resolve_params(Some(ModelKind::Rig), args.rig_params.as_deref())?;
    let rig = Model::new(&rig_params);
    let scaled = plan
        .profile()
        .scaled(rig.orbit_period_s() / model.orbit_period_s(), rig.l_m / model.l_m);
    Ok((rig_params, scaled))
}

/// How far the tension falls below its bound at worst [N] (0: it never does).
fn tension_dip_n(violations: &[Violation]) -> f64 {
    violations
        .iter()
        .filter(|v| v.quantity == "T_N")
        .map(|v| v.limit - v.worst_value)
        .fold(0.0, f64::max)
}

/// Writes the profile CSV to `out`, making its directory if need be.
fn write_csv(out: &Path, traj: &Trajectory) -> anyhow::Result<()> {
    if let Some(dir) = out.parent().filter(|d| !d.as_os_str().is_empty()) {
        std::fs::create_dir_all(dir).with_context(|| format!("cannot create {}", dir.display()))?;
    }
    let file = File::create(out).with_context(|| format!("cannot create {}", out.display()))?;
    write_profile_csv(BufWriter::new(file), traj).with_context(|| format!("cannot write {}", out.display()))
}

/// --plot: the `.png` beside the CSV, the plan over the constant-speed transit.
fn plot(args: &PlanArgs, c: &Checked, traj: &Trajectory) -> anyhow::Result<()> {
    let png = args.out.with_extension("png");
    draw_with_constant(
        &png,
        &c.target,
        traj,
        args.direction,
        &format!("{:?} plan", args.terminal),
        &format!(
            "{} model, terminal {:?}, {}{}",
            c.target_params.kind().name(),
            args.terminal,
            args.min_tension_n
                .map_or("no tension bound".to_string(), |t| format!("T >= {t} N")),
            if args.scale_to.is_some() {
                " (planned on the orbit)"
            } else {
                ""
            }
        ),
    )
}

/// The `.json` report: the plan on `params` (the planning model) and its
/// re-simulation `traj` on the target; `scaled`: re-expressed on the rig.
fn report(c: &Checked, params: &ModelParams, scaled: bool, tf_orbits: f64, traj: &Trajectory) -> PlanReport {
    let plan = &c.plan;
    let transit = &traj.samples[..=traj.tf_index];
    let t_min = transit.iter().fold(
        (f64::INFINITY, 0.0),
        |a, s| if s.t_n < a.0 { (s.t_n, s.t_s) } else { a },
    );
    PlanReport {
        model: c.target_params.kind().name(),
        params: c.target_params.clone(),
        planned_on: params.kind().name(),
        request: c.req.clone(),
        tf_orbits,
        j: plan.j,
        j_terminal: plan.j_terminal,
        j_control: plan.j_control,
        terminal_state: if scaled {
            TerminalState::from_trajectory(traj)
        } else {
            plan.terminal_state()
        },
        terminal_state_resimulated: TerminalState::from_trajectory(traj),
        t_min_n: t_min.0,
        t_min_t_orbits: t_min.1 / c.target.orbit_period_s(),
        intervals: plan.grid.intervals,
        substeps: plan.grid.substeps,
        refinements: plan.refinements.clone(),
        iterations: plan.iterations,
        kkt_residual: plan.kkt_residual,
        constraint_residual: plan.constraint_residual,
        tension_violation_n: plan.tension_violation_n,
        wall_s: plan.wall_s,
        violations: c.violations.clone(),
    }
}

fn print_violations(file: &Path, violations: &[Violation]) {
    for v in violations {
        eprintln!("{}: infeasible: {v}", file.display());
    }
}

/// Plots a planned transit over the constant-speed one of the same direction and tf.
pub fn draw_with_constant(
    png: &Path,
    model: &Model,
    traj: &Trajectory,
    direction: Direction,
    label: &str,
    about: &str,
) -> anyhow::Result<()> {
    let constant = reel_constant_speed(model, direction, traj.tf_s)?;
    let opts = SimOptions {
        samples: traj.tf_index + 1,
        observe_s: traj.samples[traj.samples.len() - 1].t_s - traj.tf_s,
        ..SimOptions::default()
    };
    let reference = simulate(model, &constant, &opts)?;
    let period = model.orbit_period_s();
    let series = [
        Series::from_trajectory("constant speed", &reference, model.l_m, period),
        Series::from_trajectory(label, traj, model.l_m, period),
    ];
    let title = format!("{about}: {direction:?}, tf = {:.2} orbits", traj.tf_s / period);
    plot_panels(png, &title, &series)?;
    Ok(())
}

pub fn run_check(args: CheckArgs) -> anyhow::Result<()> {
    let params = resolve_params(args.model, args.params.as_deref())?;
    let model = Model::new(&params);
    let mut limits = Limits::from_params(&params, args.margin_m);
    if let Some(t) = args.min_tension_n {
        limits.min_tension_n = Some(t);
    }
    let profile = SampledProfile::from_csv_path(&args.file, model.l_m)?;
    let (violations, _) =
        check_profile(&model, &profile, &limits, CHECK_SAMPLES).context("simulating the profile failed")?;
    if args.json {
        println!(
            "{}",
            serde_json::json!({
                "file": args.file.display().to_string(),
                "feasible": violations.is_empty(),
                "transit_s": profile.duration_s(),
                "limits": limits,
                "violations": violations,
            })
        );
    }
    if violations.is_empty() {
        if !args.json {
            println!(
                "{}: feasible ({:.3} s transit)",
                args.file.display(),
                profile.duration_s()
            );
        }
        return Ok(());
    }
    print_violations(&args.file, &violations);
    Err(Refused(format!("{}: {} violation(s)", args.file.display(), violations.len())).into())
}
