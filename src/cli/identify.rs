//! `tetherlab identify RUN_DIR...`: the rig model fitted to recorded runs.

use std::path::PathBuf;

use anyhow::{bail, Context};
use clap::Args;

use tetherlab::dynamics::{ModelParams, RigParams};
use tetherlab::identify::{identify, load_run, params_toml};

#[derive(Debug, Args)]
pub struct IdentifyArgs {
    /// Run directories (from `run` or `dry-run`) of the same rig.
    #[arg(required = true)]
    runs: Vec<PathBuf>,
    /// The rig model to start from (a `--params` TOML); default: the paper's rig.
    #[arg(long)]
    params: Option<PathBuf>,
    /// Directory for `identify.json` and `params.toml` (the fitted model, for `--params`).
    #[arg(long)]
    out: PathBuf,
}

pub fn run(a: IdentifyArgs) -> anyhow::Result<()> {
    let base: RigParams = match &a.params {
        Some(p) => match ModelParams::load(p)? {
            ModelParams::Rig(r) => r,
            ModelParams::Orbit(_) => bail!("{}: expected a rig model (model = \"rig\")", p.display()),
        },
        None => RigParams::default(),
    };
    let runs = a
        .runs
        .iter()
        .map(|d| load_run(d, base.l_m))
        .collect::<Result<Vec<_>, _>>()?;
    for r in &runs {
        if let Some(i) = &r.interrupted {
            eprintln!("identify: {}: {i}; fitting what it recorded", r.dir.display());
        }
        if r.motion == tetherlab::identify::MotionSource::Commanded {
            eprintln!(
                "identify: {}: no motion.csv (a run recorded before the executed motion was): fitting its commanded profile.csv",
                r.dir.display()
            );
        }
    }
    let fit = identify(&base, &runs).context("identify")?;
    std::fs::create_dir_all(&a.out).with_context(|| format!("cannot create {}", a.out.display()))?;
    std::fs::write(a.out.join("identify.json"), serde_json::to_string_pretty(&fit)?)?;
    let params = a.out.join("params.toml");
    std::fs::write(&params, params_toml(&fit.params))?;
    println!(
        "c = {:.5} ± {:.5} 1/s (start {:.5}); phi = {:.4} ± {:.4} deg (start {:.3}); g sin phi = {:.5} ± {:.5} m/s^2",
        fit.c_per_s[0],
        fit.c_per_s[1],
        base.drag_per_s(),
        fit.phi_deg[0],
        fit.phi_deg[1],
        base.phi_deg,
        fit.g_sin_phi_mps2[0],
        fit.g_sin_phi_mps2[1]
    );
    for (r, d) in fit.release_rad.iter().zip(&a.runs) {
        println!(
            "{}: released at th1 {:+.4} ± {:.4}, th2 {:+.4} ± {:.4} rad",
            d.display(),
            r[0][0],
            r[0][1],
            r[1][0],
            r[1][1]
        );
    }
    println!(
        "residual RMS {:.3} mrad before, {:.3} mrad after, over {} frames; wrote {} and {}",
        fit.rms_before_rad * 1e3,
        fit.rms_after_rad * 1e3,
        fit.frames,
        a.out.join("identify.json").display(),
        params.display()
    );
    Ok(())
}
