//! `tetherlab simulate`.

use std::fs::File;
use std::io::BufWriter;
use std::path::PathBuf;

use anyhow::{bail, Context};
use clap::Args;

use tetherlab::check::reel_constant_speed;
use tetherlab::dynamics::{Model, ModelKind};
use tetherlab::plot::{plot_panels, Series};
use tetherlab::profile::{ConstantSpeed, Direction, Profile, SampledProfile};
use tetherlab::simulate::{simulate, write_trajectory_csv, SimOptions, Summary, Tolerances};

use super::resolve_params;

#[derive(Debug, Args)]
pub struct SimulateArgs {
    /// Which model to integrate.
    #[arg(long, value_enum)]
    model: Option<ModelKind>,
    /// Parameter file (TOML); default: the paper preset of --model.
    #[arg(long)]
    params: Option<PathBuf>,
    /// Transit direction (required for `--profile constant`; checked against a file).
    #[arg(long, value_enum)]
    direction: Option<Direction>,
    /// Transit time in orbits (required for `--profile constant`; checked against a file).
    #[arg(long)]
    tf_orbits: Option<f64>,
    /// `constant` for the constant-speed transit (on the rig, with the
    /// reel's smooth ramps; see README), or a profile CSV with columns
    /// t_s,L1_m[,L1dot_mps,L1ddot_mps2].
    #[arg(long, default_value = "constant")]
    profile: String,
    /// With `--profile constant`: ramp at this peak acceleration [m/s^2]
    /// instead of the largest that keeps the rig's tethers taut.
    #[arg(long, conflicts_with = "ideal_steps")]
    ramp_mps2: Option<f64>,
    /// With `--profile constant`: the paper's ideal speed steps, on the rig too
    /// (what the paper's Table 1 integrates; no reel can run it).
    #[arg(long)]
    ideal_steps: bool,
    /// Output directory for trajectory.csv, trajectory.png and summary.json.
    #[arg(long, default_value = "out/simulate")]
    out: PathBuf,
    /// Print the summary as one JSON object on stdout.
    #[arg(long)]
    json: bool,
    /// Samples over the transit, both ends included.
    #[arg(long, default_value_t = 1001)]
    samples: usize,
    /// Rest time after the stop, in orbits, to watch the residual libration.
    #[arg(long, default_value_t = 0.0)]
    observe_orbits: f64,
    /// Relative tolerance of the integrator.
    #[arg(long, default_value_t = 1e-10)]
    rtol: f64,
    /// Absolute tolerance [rad; rad per orbit-rate unit for rates].
    #[arg(long, default_value_t = 1e-12)]
    atol: f64,
}

pub fn run(args: SimulateArgs) -> anyhow::Result<()> {
    let params = resolve_params(args.model, args.params.as_deref())?;
    let model = Model::new(&params);
    let period_s = model.orbit_period_s();
    if args.samples < 2 {
        bail!("--samples must be at least 2, got {}", args.samples);
    }
    if !(args.observe_orbits >= 0.0 && args.observe_orbits.is_finite()) {
        bail!(
            "--observe-orbits must be a finite number >= 0, got {}",
            args.observe_orbits
        );
    }
    if !(args.rtol > 0.0 && args.atol > 0.0) {
        bail!("--rtol and --atol must be > 0");
    }
    let profile = build_profile(&args, &model, period_s)?;

    let opts = SimOptions {
        tol: Tolerances {
            rtol: args.rtol,
            atol: args.atol,
        },
        samples: args.samples,
        observe_s: args.observe_orbits * period_s,
        initial: [0.0; 4],
    };
    let traj = simulate(&model, profile.as_ref(), &opts).context("simulation failed")?;
    let summary = Summary::new(&traj, period_s);

    std::fs::create_dir_all(&args.out)
        .with_context(|| format!("cannot create output directory {}", args.out.display()))?;
    let csv_path = args.out.join("trajectory.csv");
    let file = File::create(&csv_path).with_context(|| format!("cannot create {}", csv_path.display()))?;
    write_trajectory_csv(BufWriter::new(file), &traj, period_s)
        .with_context(|| format!("cannot write {}", csv_path.display()))?;
    let json = serde_json::to_string_pretty(&summary)?;
    let json_path = args.out.join("summary.json");
    std::fs::write(&json_path, &json).with_context(|| format!("cannot write {}", json_path.display()))?;
    let png_path = args.out.join("trajectory.png");
    let kind = params.kind().name();
    let title = format!(
        "{kind} model, {} profile, tf = {:.3} orbits",
        args.profile,
        traj.tf_s / period_s
    );
    plot_panels(
        &png_path,
        &title,
        &[Series::from_trajectory(&args.profile, &traj, model.l_m, period_s)],
    )?;

    if args.json {
        println!("{}", serde_json::to_string(&summary)?);
    } else {
        print_human(&summary, &args.out);
    }
    Ok(())
}

fn build_profile(args: &SimulateArgs, model: &Model, period_s: f64) -> anyhow::Result<Box<dyn Profile>> {
    if args.profile == "constant" {
        let (Some(direction), Some(tf_orbits)) = (args.direction, args.tf_orbits) else {
            bail!("--profile constant needs --direction ascent|descent and --tf-orbits X");
        };
        if !(tf_orbits > 0.0 && tf_orbits.is_finite()) {
            bail!("--tf-orbits must be a finite number > 0, got {tf_orbits}");
        }
        let tf_s = tf_orbits * period_s;
        let (a, b) = direction.endpoints_m(model.l_m, model.e_m);
        let profile = match (args.ideal_steps, args.ramp_mps2) {
            (true, _) => ConstantSpeed::new(a, b, tf_s, None)?,
            (false, Some(peak)) if peak > 0.0 && peak.is_finite() => ConstantSpeed::new(a, b, tf_s, Some(peak))?,
            (false, Some(peak)) => bail!("--ramp-mps2 must be a finite number > 0, got {peak}"),
            (false, None) => reel_constant_speed(model, direction, tf_s)?,
        };
        return Ok(Box::new(profile));
    }
    if args.ideal_steps || args.ramp_mps2.is_some() {
        bail!("--ideal-steps and --ramp-mps2 shape `--profile constant`, not a profile file");
    }
    let path = PathBuf::from(&args.profile);
    let p = SampledProfile::from_csv_path(&path, model.l_m)?;
    let tf_file = p.duration_s() / period_s;
    if let Some(tf) = args.tf_orbits {
        if (tf - tf_file).abs() > 1e-6 * tf_file {
            bail!(
                "--tf-orbits {tf} disagrees with {}, which lasts {tf_file:.6} orbits",
                path.display()
            );
        }
    }
    if let Some(direction) = args.direction {
        let (start, end) = (p.at(0.0).l1_m, p.at(p.duration_s()).l1_m);
        let file_dir = if end > start {
            Direction::Descent
        } else {
            Direction::Ascent
        };
        if file_dir != direction {
            bail!(
                "--direction {direction:?} disagrees with {}, whose L1 goes from {start} m to {end} m",
                path.display()
            );
        }
    }
    Ok(Box::new(p))
}

fn print_human(s: &Summary, out: &std::path::Path) {
    println!("transit: tf = {:.4} orbits ({:.3} s)", s.tf_orbits, s.tf_s);
    println!(
        "at tf: theta1 = {:.6e} rad, theta2 = {:.6e} rad",
        s.theta1_tf_rad, s.theta2_tf_rad
    );
    println!(
        "rates at tf before stop: {:.6e}, {:.6e} rad/s; after stop: {:.6e}, {:.6e} rad/s",
        s.theta1dot_tf_radps, s.theta2dot_tf_radps, s.theta1dot_tf_after_stop_radps, s.theta2dot_tf_after_stop_radps
    );
    println!(
        "peak |theta1| = {:.5} rad at {:.4} orbits; peak |theta2| = {:.5} rad at {:.4} orbits",
        s.theta1_peak_abs_rad, s.theta1_peak_t_orbits, s.theta2_peak_abs_rad, s.theta2_peak_t_orbits
    );
    println!(
        "T min = {:.6} N at {:.4} orbits; T2 min = {:.6} N",
        s.t_min_n, s.t_min_t_orbits, s.t2_min_n
    );
    println!("wrote {}/trajectory.csv, trajectory.png, summary.json", out.display());
}
