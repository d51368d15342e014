//! `tetherlab-sim`: the simulated rig (the firmware core on emulated pins) on a pseudo-terminal. Prints
//! the device path on stdout (first line), then runs until killed or until
//! `--seconds` have passed; shutdowns are reported on stderr. With
//! `--l1-start-m` the rig physics runs on the executed reel steps; with
//! `--camera-socket` too, the synthetic camera streams frames of it there.

use anyhow::Context;
use clap::Parser;
use firmware_core::FirmwareConfig;
use firmware_protocol::message::Axis;
use hil_sim::camera::{Camera, CameraOptions};
use hil_sim::external::External;
use hil_sim::physics::Physics;
use hil_sim::runtime::{Faults, LinkReport, Sim, TruthSource};
use hil_sim::stream::{serve, StreamOptions};
use std::os::unix::net::UnixListener;
use tetherlab::dynamics::{Model, ModelParams};
use tetherlab::link::scale::AxisScale;
use tetherlab::sim_options::SimOptions;
use tetherlab::vision::Calibration;

/// Simulated rig firmware behind a pseudo-terminal.
#[derive(Debug, Parser)]
#[command(name = "tetherlab-sim", version, about)]
struct Cli {
    #[command(flatten)]
    options: SimOptions,
}

/// The options, as the rest of this file reads them.
type Args = SimOptions;

fn main() -> anyhow::Result<()> {
    exit_with_parent();
    let a = Cli::parse().options;
    validate(&a)?;
    let faults = Faults::from_options(&a.faults, a.sim_time_scale);
    let (mut cfg, switches) = firmware_config(&a)?;
    let model = rig_model(&a)?;
    let physics = a.l1_start_m.map(|l1| {
        let p = Physics::new(model.clone(), l1, f64::from(a.reel_steps_per_m)).with_clamp_angles([
            a.faults.sim_release_theta1_rad.unwrap_or(0.0),
            a.faults.sim_release_theta2_rad.unwrap_or(0.0),
        ]);
        match (a.slider_steps_per_m, a.slider_start_r_m) {
            (Some(spm), Some(r)) => p.with_slider(r, f64::from(spm)),
            _ => p,
        }
    });
    // The MCU: the core here behind a pty, or an external one whose pin events we read.
    let rig = match &a.mcu_events {
        Some(events) => {
            anyhow::ensure!(
                Faults {
                    seed: Faults::default().seed,
                    ..faults
                } == Faults::default()
                    && a.receive_window == 16,
                "--mcu-events: the MCU is external; the --sim-* link faults and --receive-window apply only to the built-in one"
            );
            cfg.clock_hz = a.mcu_clock_hz;
            let ext = External::start(events, a.mcu_clock_hz, physics)
                .with_context(|| format!("cannot open the MCU's event stream {}", events.display()))?;
            Rig::External(ext, events.clone())
        }
        None => Rig::Own(
            Sim::start_rig(cfg, faults, physics, a.lockstep.as_deref(), switches)
                .context("cannot open a pseudo-terminal or the lockstep socket")?,
        ),
    };
    if let Some(path) = &a.camera_socket {
        serve_camera(&a, path, &rig, model, faults.seed, f64::from(cfg.clock_hz))?;
    }
    println!("{}", rig.device().display());
    // In fast mode the watchdog counts wall time (MCU ticks over the time scale): so do the silences.
    report_until_done(&a, &rig, f64::from(cfg.clock_hz) * a.sim_time_scale.unwrap_or(1.0))
}

/// The options' ranges, checked before anything starts.
fn validate(a: &Args) -> anyhow::Result<()> {
    a.faults.validate().map_err(anyhow::Error::msg)?;
    if let Some(s) = a.sim_time_scale {
        anyhow::ensure!(s > 0.0 && s.is_finite(), "--sim-time-scale must be > 0, got {s}");
    }
    anyhow::ensure!(
        a.camera_fps > 0.0 && a.camera_fps.is_finite(),
        "--camera-fps must be > 0, got {}",
        a.camera_fps
    );
    anyhow::ensure!(
        (0..=100).contains(&a.jpeg_quality),
        "--jpeg-quality must be 0 to 100, got {}",
        a.jpeg_quality
    );
    anyhow::ensure!(
        (1..=16).contains(&a.receive_window),
        "--receive-window must be 1 to 16, got {}",
        a.receive_window
    );
    anyhow::ensure!(
        a.reel_steps_per_m > 0.0 && a.shaft_steps_per_rev > 0.0,
        "--reel-steps-per-m and --shaft-steps-per-rev must be > 0"
    );
    Ok(())
}

/// The emulated MCU's configuration, and the rig's switches at true motor
/// positions [steps] from where the simulator starts.
fn firmware_config(a: &Args) -> anyhow::Result<(FirmwareConfig, [Option<i32>; 3])> {
    let mut cfg = FirmwareConfig::paper_rig();
    cfg.receive_window = a.receive_window;
    cfg.axes[Axis::Reel].steps_per_unit = a.reel_steps_per_m;
    cfg.axes[Axis::MainShaft].steps_per_unit = a.shaft_steps_per_rev;
    let mut switches = [None; 3];
    if let Some(spm) = a.slider_steps_per_m {
        anyhow::ensure!(spm > 0.0, "--slider-steps-per-m must be > 0, got {spm}");
        cfg.axes[Axis::Slider] = firmware_protocol::message::AxisCaps {
            present: true,
            steps_per_unit: spm,
            max_step_rate_hz: 20_000,
            queue_capacity: 128,
            min_position: -spm as i32,
            max_position: spm as i32,
        };
        if let (Some(home), Some(start)) = (a.slider_home_r_m, a.slider_start_r_m) {
            switches[2] = Some(AxisScale::linear(f64::from(spm), start).steps(home).round() as i32);
        }
    }
    if let (Some(home), Some(start)) = (a.reel_home_l1_m, a.l1_start_m) {
        switches[0] = Some(
            AxisScale::linear(f64::from(a.reel_steps_per_m), start)
                .steps(home)
                .round() as i32,
        );
    }
    Ok((cfg, switches))
}

/// The simulated rig's own physics: --sim-params (model error on purpose), else the run's --params.
fn rig_model(a: &Args) -> anyhow::Result<Model> {
    let model = match a.faults.sim_params.as_ref().or(a.params.as_ref()) {
        Some(p) => ModelParams::load(p)?,
        None => ModelParams::preset("rig-paper").context("preset")?,
    };
    anyhow::ensure!(
        matches!(model, ModelParams::Rig(_)),
        "--params must describe the rig (model = \"rig\")"
    );
    Ok(Model::new(&model))
}

/// The synthetic camera, streaming the rig's truth on the Unix socket `path`.
fn serve_camera(
    a: &Args,
    path: &std::path::Path,
    rig: &Rig,
    model: Model,
    seed: u64,
    clock_hz: f64,
) -> anyhow::Result<()> {
    anyhow::ensure!(
        a.l1_start_m.is_some(),
        "--camera-socket needs --l1-start-m (the physics)"
    );
    let cal_path = a.calibration.as_ref().context("--camera-socket needs --calibration")?;
    let cal = Calibration::load(cal_path)?;
    let _ = std::fs::remove_file(path);
    let listener = UnixListener::bind(path).with_context(|| format!("cannot listen on {}", path.display()))?;
    let opts = StreamOptions {
        fps: a.camera_fps,
        drop_rate: a.faults.sim_drop_frame_rate.unwrap_or(0.0),
        jpeg_quality: a.jpeg_quality,
        seed,
        clock_hz,
        shaft: tetherlab::link::scale::AxisScale::rotary(f64::from(a.shaft_steps_per_rev)),
        from_zero: a.lockstep.is_some(),
    };
    serve(
        listener,
        Camera::new(&cal, CameraOptions::default()),
        model,
        rig.truth(),
        opts,
    )?;
    Ok(())
}

/// Runs until killed or `--seconds`: shutdowns on stderr as they come, the
/// link report (silences on the watchdog's `hz`) rewritten every 0.2 s.
fn report_until_done(a: &Args, rig: &Rig, hz: f64) -> anyhow::Result<()> {
    let start = tetherlab::clock::Stopwatch::start();
    let mut reported = 0;
    let mut written = start;
    while a.seconds.is_none_or(|s| start.elapsed_s() < s) {
        std::thread::sleep(std::time::Duration::from_millis(50));
        let rep = rig.link_report(hz);
        for (reason, clock) in rep.shutdowns.iter().skip(reported) {
            eprintln!("tetherlab-sim: shutdown {reason} at MCU clock {clock}");
        }
        reported = rep.shutdowns.len();
        if let Some(path) = &a.report {
            if written.elapsed_s() >= 0.2 {
                written = tetherlab::clock::Stopwatch::start();
                write_report(path, &rep)?;
            }
        }
    }
    Ok(())
}

/// Replaces `path` by the report at once (a reader never sees half a file).
fn write_report(path: &std::path::Path, rep: &LinkReport) -> anyhow::Result<()> {
    let tmp = path.with_extension("json.tmp");
    std::fs::write(&tmp, serde_json::to_vec_pretty(rep)?).with_context(|| format!("cannot write {}", tmp.display()))?;
    std::fs::rename(&tmp, path).with_context(|| format!("cannot replace {}", path.display()))
}

/// Where the MCU of the simulated rig runs.
enum Rig {
    /// The firmware core in this process, behind a pty.
    Own(Sim),
    /// An external MCU (QEMU) and the path of its event stream.
    External(External, std::path::PathBuf),
}

impl Rig {
    /// The first stdout line: the pty of the built-in MCU, or the event stream read.
    fn device(&self) -> &std::path::Path {
        match self {
            Rig::Own(s) => &s.device,
            Rig::External(_, p) => p,
        }
    }

    fn link_report(&self, clock_hz: f64) -> LinkReport {
        match self {
            Rig::Own(s) => s.link_report(clock_hz),
            Rig::External(e, _) => e.link_report(clock_hz),
        }
    }

    fn truth(&self) -> TruthSource {
        match self {
            Rig::Own(s) => s.truth(),
            Rig::External(e, _) => e.truth(),
        }
    }
}

/// How often the simulator looks for its parent.
const PARENT_POLL: std::time::Duration = std::time::Duration::from_millis(50);

/// Ends the simulator when the process that started it is gone, even by
/// `kill -9`: its parent then changes (to init or a subreaper). A simulated
/// rig nobody drives must not keep its pty, its camera socket and a CPU.
fn exit_with_parent() {
    let parent = std::os::unix::process::parent_id();
    let watch = move || loop {
        std::thread::sleep(PARENT_POLL);
        if std::os::unix::process::parent_id() != parent {
            eprintln!("tetherlab-sim: its host (pid {parent}) is gone: exiting");
            std::process::exit(3);
        }
    };
    if let Err(e) = std::thread::Builder::new().name("parent-watch".into()).spawn(watch) {
        eprintln!("tetherlab-sim: cannot watch its host ({e}): it will outlive a killed host");
    }
}
