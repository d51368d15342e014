//! `tetherlab run` (the rig) and `tetherlab dry-run` (the simulated rig, a
//! `tetherlab-sim` process on a pty with its camera on a Unix socket).

use std::path::{Path, PathBuf};
use std::sync::Arc;
use std::time::Duration;

use anyhow::{bail, Context};
use clap::Args;

use tetherlab::clock::WallClock;
use tetherlab::closed_loop::LoopConfig;
use tetherlab::daemon::summary::{McuLink, Summary};
use tetherlab::daemon::{
    execute, not_started, Backlog, CameraEndpoint, Endpoints, ResolvedRig, RunDir, RunOutcome, RunRequest, RunStatus,
    START_TIMEOUT,
};
use tetherlab::link::serial::SerialLink;
use tetherlab::lockstep::Lockstep;
use tetherlab::profile::SampledProfile;
use tetherlab::qemu::{self, QemuMcu};
use tetherlab::rig_config::CameraDevice;
use tetherlab::sim_child::SimChild;
pub use tetherlab::sim_options::SimFaults;
use tetherlab::sim_options::SimOptions;

use super::monitor::MonitorArgs;

#[derive(Debug, Args)]
pub struct RunArgs {
    /// Rig configuration (TOML; see calibration/rig.example.toml).
    #[arg(long)]
    config: PathBuf,
    /// Climber profile CSV (t_s, L1_m), e.g. from `tetherlab plan`.
    #[arg(long)]
    profile: PathBuf,
    /// Serial device of the motion controller (default: the config's `serial.port`).
    #[arg(long)]
    port: Option<PathBuf>,
    /// Camera: an OpenCV index or a path / URL (default: the config's `camera.device`).
    #[arg(long)]
    camera: Option<String>,
    /// Run name (the directory is `<runs-dir>/<UTC time>-<name>`).
    #[arg(long, default_value = "run")]
    name: String,
    /// Where run directories go.
    #[arg(long, default_value = "runs")]
    runs_dir: PathBuf,
    /// Re-plan the rest of the transit from the live angles every 0.1 s
    /// (both angles hard at tf; each re-plan checked against the limits
    /// before it replaces the queued reel motion). Records in replans.jsonl.
    #[arg(long)]
    closed_loop: bool,
    /// How long the camera may take to give its first frame [s].
    #[arg(long, default_value_t = START_TIMEOUT.as_secs_f64())]
    start_timeout_s: f64,
    #[command(flatten)]
    monitor: MonitorArgs,
}

#[derive(Debug, Args)]
pub struct DryRunArgs {
    /// Rig configuration (default: the built-in paper rig, calibration/paper-rig.toml).
    #[arg(long)]
    pub config: Option<PathBuf>,
    /// Climber profile CSV (t_s, L1_m).
    #[arg(long)]
    pub profile: PathBuf,
    /// Rig model parameters for the prediction (a `--params` TOML, e.g. from
    /// `tetherlab identify`), instead of the configuration's `model_params`.
    #[arg(long)]
    pub params: Option<PathBuf>,
    /// Virtual time: the simulated MCU clock runs faster than the wall clock.
    #[arg(long)]
    pub fast: bool,
    /// With --fast: MCU clock speed over the wall clock.
    #[arg(long, default_value_t = 8.0)]
    pub time_scale: f64,
    /// Run name.
    #[arg(long, default_value = "dry-run")]
    pub name: String,
    /// Where run directories go.
    #[arg(long, default_value = "runs")]
    pub runs_dir: PathBuf,
    /// Re-plan the rest of the transit from the live angles every 0.1 s
    /// (real time only: see `run --help`).
    #[arg(long)]
    pub closed_loop: bool,
    /// The simulated rig's MCU: `sim`, the firmware core inside tetherlab-sim;
    /// `qemu`, the firmware image booted in qemu-system-arm (real time only).
    #[arg(long, value_enum, default_value_t = Mcu::Sim)]
    pub mcu: Mcu,
    /// With --mcu qemu: the firmware image.
    #[arg(long, default_value = qemu::DEFAULT_IMAGE)]
    pub qemu_firmware: PathBuf,
    /// How long the simulated rig (and QEMU) may take to print its pty, and
    /// its camera to give the first frame [s].
    #[arg(long, default_value_t = START_TIMEOUT.as_secs_f64())]
    pub start_timeout_s: f64,
    /// A recording as the camera instead of the simulated one (an MJPEG AVI,
    /// with its frame_times.csv beside it): played in real time at its own
    /// frame rate, from the start again when it ends, for a camera the
    /// simulator cannot render live (5 MP at 60 fps). Its frames do not show
    /// this rig: the angles are the recording's. The configuration's camera
    /// calibration must be the recording's. Real time only
    #[arg(long, value_name = "VIDEO")]
    pub camera_recording: Option<PathBuf>,
    #[command(flatten)]
    pub faults: SimFaults,
    #[command(flatten)]
    pub monitor: MonitorArgs,
}

/// Where a dry-run's MCU runs.
#[derive(Debug, Clone, Copy, PartialEq, Eq, clap::ValueEnum)]
pub enum Mcu {
    /// The firmware core in the simulator process.
    Sim,
    /// The firmware image in QEMU (mps2-an386).
    Qemu,
}

pub fn run(args: RunArgs) -> anyhow::Result<()> {
    let rig = ResolvedRig::load(Some(&args.config))?;
    let profile = SampledProfile::from_csv_path(&args.profile, rig.l_m())?;
    let camera = match &args.camera {
        Some(c) => CameraDevice::parse(c),
        None => rig.config.camera.device.clone(),
    };
    let port = args.port.clone().unwrap_or_else(|| rig.port());
    let camera = CameraEndpoint::from_device(camera);
    let baud = rig.config.serial.baud;
    let req = RunRequest {
        rig,
        profile_path: args.profile.clone(),
        profile,
        name: args.name.clone(),
        dry_run: false,
        simulator: Vec::new(),
        progress: true,
        pace: None,
        closed_loop: args.closed_loop.then(LoopConfig::default),
        start_timeout: start_timeout(args.start_timeout_s)?,
        monitor: None,
    };
    let dir = RunDir::create(&args.runs_dir, &args.name)?;
    let mut req = req;
    req.monitor = args.monitor.start(&dir.path.display().to_string())?;
    // The rig's endpoints: its serial device and camera, on one wall clock.
    let clock = WallClock::shared();
    let (link_name, camera_name) = (port.display().to_string(), camera.name());
    let link = match SerialLink::open_with(&port, baud, clock.clone()) {
        Ok(l) => l,
        Err(e) => return Err(not_started(&req, &dir, (&link_name, &camera_name), e.into())),
    };
    let endpoints = Endpoints {
        link,
        link_name,
        camera: camera.opener(&req.rig, clock, req.start_timeout),
        camera_name,
        backlog: Backlog::Shed,
        frames_show_the_rig: true,
    };
    let outcome = execute(&req, &dir, endpoints).with_context(|| format!("run directory: {}", dir.path.display()));
    MonitorArgs::linger(&req.monitor);
    report(outcome?)
}

pub fn dry_run(args: DryRunArgs) -> anyhow::Result<()> {
    let outcome = dry_run_once(&args, true)?;
    report(outcome)
}

/// One dry-run; also used by `reproduce --rig sim`. Once its directory
/// exists, every way out leaves a `summary.json` saying how it ended: a
/// simulator or QEMU that does not start is [`not_started`].
pub fn dry_run_once(args: &DryRunArgs, progress: bool) -> anyhow::Result<RunOutcome> {
    let rig = ResolvedRig::load(args.config.as_deref())?;
    let rig = match &args.params {
        Some(p) => rig.with_params(p)?,
        None => rig,
    };
    let profile = SampledProfile::from_csv_path(&args.profile, rig.l_m())?;
    validate(args)?;
    let dir = RunDir::create(&args.runs_dir, &args.name)?;
    let plan = SimRig::configure(args, &rig, &profile, &dir);
    let mut req = RunRequest {
        rig,
        profile_path: args.profile.clone(),
        profile,
        name: args.name.clone(),
        dry_run: true,
        simulator: plan.options.args(),
        progress,
        pace: None,
        closed_loop: args.closed_loop.then(LoopConfig::default),
        start_timeout: start_timeout(args.start_timeout_s)?,
        monitor: args.monitor.start(&dir.path.display().to_string())?,
    };
    let planned = (
        plan.device_name(args.mcu),
        CameraEndpoint::Socket(plan.socket.clone()).name(),
    );
    let started = dir
        .write("calibration.toml", &req.rig.calibration_text)
        .and_then(|()| plan.start(args, req.start_timeout))
        .and_then(|sim| {
            sim.endpoints(&req.rig, req.start_timeout, args.camera_recording.as_deref())
                .map(|ep| (sim, ep))
        });
    let (mut sim, endpoints) = match started {
        Ok(v) => v,
        Err(e) => return Err(not_started(&req, &dir, (&planned.0, &planned.1), e)),
    };
    req.pace = sim.pace.take();
    req.simulator = sim.args.clone();
    let mut outcome = execute(&req, &dir, endpoints).with_context(|| format!("run directory: {}", dir.path.display()));
    if !outcome.as_ref().is_ok_and(RunOutcome::completed) {
        // As a real controller would, the simulated one keeps running after an
        // abort: give its watchdog (250 ms) time to act and be logged.
        std::thread::sleep(Duration::from_millis(600));
    } else if args.mcu == Mcu::Sim {
        // Its report is rewritten every 0.2 s.
        std::thread::sleep(Duration::from_millis(300));
    }
    if let (Ok(o), Mcu::Sim) = (&mut outcome, args.mcu) {
        attach_mcu_link(o, &sim.mcu_link, &dir)?;
    }
    sim.finish();
    MonitorArgs::linger(&req.monitor);
    outcome
}

/// `--start-timeout-s` as a duration.
fn start_timeout(s: f64) -> anyhow::Result<Duration> {
    if !(s > 0.0 && s.is_finite()) {
        bail!("--start-timeout-s {s}: expected a number of seconds > 0");
    }
    Ok(Duration::from_secs_f64(s))
}

/// The combinations of options a dry-run refuses.
fn validate(args: &DryRunArgs) -> anyhow::Result<()> {
    if args.fast && !(args.time_scale > 1.0 && args.time_scale.is_finite()) {
        bail!("--time-scale {}: expected a number > 1", args.time_scale);
    }
    args.faults.validate().map_err(anyhow::Error::msg)?;
    if args.closed_loop && args.fast {
        bail!(
            "--closed-loop runs in real time: a re-plan takes milliseconds of wall clock that a lockstepped \
             MCU on virtual time would not wait for; drop --fast"
        );
    }
    if let Some(v) = &args.camera_recording {
        if args.fast {
            bail!(
                "--camera-recording plays {} in real time, as a camera: drop --fast",
                v.display()
            );
        }
        if !v.is_file() {
            bail!("--camera-recording {}: no such file", v.display());
        }
    }
    if args.mcu == Mcu::Qemu && (args.fast || !args.faults.is_empty()) {
        bail!("--mcu qemu runs in real time on the firmware image: --fast and the --sim-* faults need --mcu sim");
    }
    Ok(())
}

/// The simulated rig of one dry-run: `tetherlab-sim` (and QEMU with --mcu
/// qemu), its camera socket and, on virtual time, the lockstep socket.
///
/// Its fields drop in the order they are declared: the simulator, the
/// lockstep socket, QEMU. On an error that is all (the socket files stay);
/// after a run [`SimRig::finish`] stops the processes and removes the files.
#[derive(Debug)]
struct SimRig {
    sim: SimChild,
    /// Fast: the simulated MCU's virtual time in lockstep with this host
    /// (taken by the run request).
    pace: Option<Arc<Lockstep>>,
    qemu: Option<QemuMcu>,
    /// `tetherlab-sim`'s arguments, name and value, as the run records them.
    args: Vec<[String; 2]>,
    /// The camera's Unix socket.
    socket: PathBuf,
    /// The lockstep socket (bound only when fast).
    lock_path: PathBuf,
    /// Where the simulated MCU reports its view of the link (--mcu sim).
    mcu_link: PathBuf,
}

/// A dry-run's simulated rig before it starts: `tetherlab-sim`'s options
/// and the files it will use.
#[derive(Debug)]
struct SimPlan {
    options: SimOptions,
    /// The run directory (its logs go there).
    dir: PathBuf,
    socket: PathBuf,
    lock_path: PathBuf,
    mcu_link: PathBuf,
}

impl SimRig {
    /// The simulated rig of a dry-run of `profile` on `rig`, logging into `dir`.
    fn configure(args: &DryRunArgs, rig: &ResolvedRig, profile: &SampledProfile, dir: &RunDir) -> SimPlan {
        // Unix socket paths are short (108 bytes): a temporary name, not one inside the run directory.
        static RUNS: std::sync::atomic::AtomicU32 = std::sync::atomic::AtomicU32::new(0);
        let socket = std::env::temp_dir().join(format!(
            "tetherlab-cam-{}-{}.sock",
            std::process::id(),
            RUNS.fetch_add(1, std::sync::atomic::Ordering::Relaxed)
        ));
        let mut options = sim_options(args, rig, profile, &socket, dir);
        let mcu_link = dir.file("mcu_link.json");
        if args.mcu == Mcu::Sim {
            options.report = Some(mcu_link.clone());
        }
        SimPlan {
            options,
            dir: dir.path.clone(),
            lock_path: socket.with_extension("lockstep"),
            socket,
            mcu_link,
        }
    }
}

impl SimPlan {
    /// What the run's link was to open, for a run that never got there.
    fn device_name(&self, mcu: Mcu) -> String {
        match mcu {
            Mcu::Sim => "the pty of tetherlab-sim (not started)".into(),
            Mcu::Qemu => "the UART0 pty of QEMU (not started)".into(),
        }
    }

    /// Starts QEMU (--mcu qemu), binds the lockstep socket (--fast), then
    /// starts `tetherlab-sim`, each given `timeout` to print its pty.
    fn start(self, args: &DryRunArgs, timeout: Duration) -> anyhow::Result<SimRig> {
        let Self {
            mut options,
            dir,
            socket,
            lock_path,
            mcu_link,
        } = self;
        let log = |name: &str| dir.join(name);
        let qemu = match args.mcu {
            Mcu::Sim => None,
            Mcu::Qemu => {
                let q = QemuMcu::start_with(&args.qemu_firmware, &log("qemu.log"), &[], timeout)?;
                options.mcu_events = Some(q.events.clone());
                Some(q)
            }
        };
        let pace = if args.fast {
            let l = Lockstep::bind(&lock_path, SIM_CLOCK_HZ)
                .with_context(|| format!("cannot bind the lockstep socket {}", lock_path.display()))?;
            options.lockstep = Some(lock_path.clone());
            Some(l)
        } else {
            None
        };
        let sim_args = options.args();
        let sim = SimChild::start_within(&sim_binary()?, &options, Some(&log("sim.log")), timeout)?;
        Ok(SimRig {
            sim,
            pace,
            qemu,
            args: sim_args,
            socket,
            lock_path,
            mcu_link,
        })
    }
}

impl SimRig {
    /// The simulated rig's endpoints: its pty (QEMU's with --mcu qemu) and
    /// its camera socket, on the lockstep clock when fast.
    /// `recording`, when given, is the camera instead of the simulator's.
    fn endpoints(
        &self,
        rig: &ResolvedRig,
        timeout: Duration,
        recording: Option<&Path>,
    ) -> anyhow::Result<Endpoints<SerialLink>> {
        let port = self.qemu.as_ref().map_or(self.sim.device.clone(), |q| q.device.clone());
        let clock: tetherlab::clock::Clock = match &self.pace {
            Some(l) => l.clone(),
            None => WallClock::shared(),
        };
        let camera = match recording {
            Some(v) => CameraEndpoint::Recording(v.to_path_buf()),
            None => CameraEndpoint::Socket(self.socket.clone()),
        };
        Ok(Endpoints {
            link: SerialLink::open_with(&port, rig.config.serial.baud, clock.clone())?,
            link_name: port.display().to_string(),
            camera: camera.opener(rig, clock, timeout),
            camera_name: camera.name(),
            // A lockstep run keeps every frame (the same in every run); a real-time one sheds.
            backlog: if self.pace.is_some() {
                Backlog::Block
            } else {
                Backlog::Shed
            },
            frames_show_the_rig: recording.is_none(),
        })
    }

    /// Stops the simulator, then QEMU, and removes the sockets.
    fn finish(self) {
        drop(self.sim);
        drop(self.qemu);
        let _ = std::fs::remove_file(&self.socket);
        let _ = std::fs::remove_file(&self.lock_path);
        let _ = std::fs::remove_file(tetherlab::lockstep::sim_path(&self.lock_path));
    }
}

/// `tetherlab-sim`'s options for the rig as configured: the profile's
/// start, the camera (on `socket`), the steppers, the switches and slider,
/// the time scale and the faults.
fn sim_options(
    args: &DryRunArgs,
    rig: &ResolvedRig,
    profile: &SampledProfile,
    socket: &Path,
    dir: &RunDir,
) -> SimOptions {
    let c = &rig.config;
    // The slider starts 2 cm off its R (the homing and the move must put it right).
    let slider = c.slider.enabled.then_some(&c.slider);
    SimOptions {
        faults: args.faults.clone(),
        l1_start_m: Some(profile_start(profile)),
        camera_socket: Some(socket.to_path_buf()),
        calibration: Some(dir.file("calibration.toml")),
        camera_fps: c.camera.fps,
        reel_steps_per_m: c.reel.steps_per_m as f32,
        shaft_steps_per_rev: c.main_shaft.steps_per_rev as f32,
        params: c.model_params.clone(),
        reel_home_l1_m: c.reel.home_switch_l1_m,
        slider_steps_per_m: slider.map(|s| s.steps_per_m as f32),
        slider_home_r_m: slider.map(|s| s.home_switch_r_m),
        slider_start_r_m: slider.map(|s| s.r_m + 0.02),
        sim_time_scale: args.fast.then_some(args.time_scale),
        ..SimOptions::default()
    }
}

/// The clock of `tetherlab-sim`'s built-in MCU (`FirmwareConfig::paper_rig`) [Hz].
const SIM_CLOCK_HZ: f64 = 1e6;

/// The simulated MCU's view of the link into the summary (`mcu_link`).
fn attach_mcu_link(o: &mut RunOutcome, path: &Path, dir: &RunDir) -> anyhow::Result<()> {
    let text =
        std::fs::read_to_string(path).with_context(|| format!("the simulated MCU wrote no {}", path.display()))?;
    let link: McuLink =
        serde_json::from_str(&text).with_context(|| format!("{}: not an MCU link report", path.display()))?;
    o.summary.mcu_link = Some(link);
    o.summary.write(dir)
}

fn profile_start(p: &SampledProfile) -> f64 {
    use tetherlab::profile::Profile;
    p.at(0.0).l1_m
}

/// Prints a run's outcome; an aborted run is an error (exit code 1) naming
/// its directory, after what it recorded.
fn report(o: RunOutcome) -> anyhow::Result<()> {
    let s = &o.summary;
    println!("run directory: {}", o.dir.display());
    println!(
        "status: {}{}",
        s.status,
        s.reason.as_ref().map_or(String::new(), |r| format!(" ({r})"))
    );
    if let Some(m) = &s.mcu_link {
        print_mcu_link(m);
    }
    if !o.completed() {
        // No figures of merit for a run that did not finish: only what it recorded.
        let (word, noun) = match s.status {
            RunStatus::Stopped => ("stopped", "stop"),
            _ => ("aborted", "abort"),
        };
        println!(
            "{word}: {} camera frames and {} telemetry samples recorded up to the {noun}",
            s.camera.frames, s.reel.samples
        );
        bail!(
            "run {word}: {}; everything recorded is in {}",
            s.reason.as_deref().unwrap_or("unknown"),
            o.dir.display()
        );
    }
    print_angles(s);
    print_timing(s);
    Ok(())
}

/// The link as the (simulated) MCU saw it, on its own clock [ms].
fn print_mcu_link(m: &McuLink) {
    let ms = |v: Option<f64>| v.map_or("--".into(), |v| format!("{v:.1}"));
    println!(
        "link, on the MCU's clock: host silences p50 {} / p99 {} / max {} ms ({} ms with the simulator's own stalls); simulator loop at most {:.1} ms late",
        ms(m.host_gap_ms[0]),
        ms(m.host_gap_ms[1]),
        ms(Some(m.longest_host_silence_awake_ms)),
        ms(Some(m.longest_host_silence_ms)),
        m.longest_loop_gap_ms
    );
}

/// The figures of merit: the angles at arrival and after it [°], the
/// model's prediction, the camera against the simulator's truth [mrad] and
/// the reel's tracking [steps].
fn print_angles(s: &Summary) {
    let deg = |v: Option<f64>| v.map_or("--".into(), |v| format!("{:+.3}°", v.to_degrees()));
    println!(
        "theta(tf): th1 {} th2 {}   residual amplitude: th1 {} th2 {}",
        deg(s.theta_tf_rad[0]),
        deg(s.theta_tf_rad[1]),
        deg(s.residual_amplitude_rad[0]),
        deg(s.residual_amplitude_rad[1])
    );
    if let Some(m) = &s.model {
        println!(
            "model: theta(tf) {:+.3}° {:+.3}°, residual {:.3}° {:.3}°",
            m.theta_tf_rad[0].to_degrees(),
            m.theta_tf_rad[1].to_degrees(),
            m.residual_amplitude_rad[0].to_degrees(),
            m.residual_amplitude_rad[1].to_degrees()
        );
    }
    if let Some(t) = &s.truth {
        println!(
            "camera vs simulator truth (RMS, zero-phase): th1 {:.2} mrad, th2 {:.2} mrad over {} frames",
            1e3 * t.rms_filtered_rad[0],
            1e3 * t.rms_filtered_rad[1],
            t.samples
        );
    }
    if let Some(e) = s.reel.max_error_steps {
        println!(
            "reel: largest |executed - commanded| {e:.2} steps over {} telemetry samples",
            s.reel.samples
        );
    }
}

/// Rig and wall time [s], the latencies (p50 / p99 / max [ms]) and the camera's gaps.
fn print_timing(s: &Summary) {
    let t = &s.timing;
    let pct = |v: Option<[f64; 3]>| {
        v.map_or("--".into(), |l| {
            format!("p50 {:.2} / p99 {:.2} / max {:.2} ms", l[0], l[1], l[2])
        })
    };
    println!(
        "timing: rig {:.1} s, wall {:.1} s ({}x real time); streaming jitter {}; camera-to-estimate {}",
        t.rig_time_s,
        t.wall_time_s,
        t.speedup.map_or("--".into(), |x| format!("{x:.2}")),
        pct(t.streaming_jitter_ms),
        pct(t.camera_to_estimate_ms)
    );
    if !s.camera.gaps.is_empty() {
        println!(
            "camera: {} frames missing in {} gaps",
            s.camera.frames_missing,
            s.camera.gaps.len()
        );
    }
}

/// `tetherlab-sim`: `$TETHERLAB_SIM`, else beside this executable, else on PATH.
fn sim_binary() -> anyhow::Result<PathBuf> {
    if let Some(p) = std::env::var_os("TETHERLAB_SIM") {
        return Ok(PathBuf::from(p));
    }
    let exe = std::env::current_exe().context("cannot locate the tetherlab executable")?;
    for dir in exe.parent().into_iter().chain(exe.parent().and_then(Path::parent)) {
        let p = dir.join("tetherlab-sim");
        if p.is_file() {
            return Ok(p);
        }
    }
    if let Some(path) = std::env::var_os("PATH") {
        for d in std::env::split_paths(&path) {
            let p = d.join("tetherlab-sim");
            if p.is_file() {
                return Ok(p);
            }
        }
    }
    bail!(
        "cannot find the simulated rig `tetherlab-sim` beside {} or on PATH: build it with `cargo build --release --workspace` (or set TETHERLAB_SIM)",
        exe.display()
    )
}
