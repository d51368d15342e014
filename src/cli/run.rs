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
use tetherlab::daemon::{execute, Backlog, CameraEndpoint, Endpoints, ResolvedRig, RunDir, RunOutcome, RunRequest};
use tetherlab::link::serial::SerialLink;
use tetherlab::lockstep::Lockstep;
use tetherlab::profile::SampledProfile;
use tetherlab::qemu::{self, QemuMcu};
use tetherlab::rig_config::CameraDevice;
use tetherlab::sim_child::SimChild;
pub use tetherlab::sim_options::SimFaults;
use tetherlab::sim_options::SimOptions;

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
    #[command(flatten)]
    pub faults: SimFaults,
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
    // The rig's endpoints: its serial device and camera, on one wall clock.
    let clock = WallClock::shared();
    let link = SerialLink::open_with(&port, rig.config.serial.baud, clock.clone())?;
    let endpoints = Endpoints {
        link,
        link_name: port.display().to_string(),
        camera: camera.opener(&rig, clock),
        camera_name: camera.name(),
        backlog: Backlog::Shed,
    };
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
    };
    let dir = RunDir::create(&args.runs_dir, &args.name)?;
    report(execute(&req, &dir, endpoints).with_context(|| format!("run directory: {}", dir.path.display()))?)
}

pub fn dry_run(args: DryRunArgs) -> anyhow::Result<()> {
    let outcome = dry_run_once(&args, true)?;
    report(outcome)
}

/// One dry-run; also used by `reproduce --rig sim`.
pub fn dry_run_once(args: &DryRunArgs, progress: bool) -> anyhow::Result<RunOutcome> {
    let rig = ResolvedRig::load(args.config.as_deref())?;
    let rig = match &args.params {
        Some(p) => rig.with_params(p)?,
        None => rig,
    };
    let profile = SampledProfile::from_csv_path(&args.profile, rig.l_m())?;
    validate(args)?;
    let dir = RunDir::create(&args.runs_dir, &args.name)?;
    dir.write("calibration.toml", &rig.calibration_text)?;
    let mut sim = SimRig::start(args, &rig, &profile, &dir)?;
    let endpoints = sim.endpoints(&rig)?;
    let req = RunRequest {
        rig,
        profile_path: args.profile.clone(),
        profile,
        name: args.name.clone(),
        dry_run: true,
        simulator: sim.args.clone(),
        progress,
        pace: sim.pace.take(),
        closed_loop: args.closed_loop.then(LoopConfig::default),
    };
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
    outcome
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

impl SimRig {
    /// Starts QEMU (--mcu qemu), binds the lockstep socket (--fast), then
    /// starts `tetherlab-sim`, logging into `dir`.
    fn start(args: &DryRunArgs, rig: &ResolvedRig, profile: &SampledProfile, dir: &RunDir) -> anyhow::Result<Self> {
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
        let qemu = match args.mcu {
            Mcu::Sim => None,
            Mcu::Qemu => {
                let q = QemuMcu::start(&args.qemu_firmware, &dir.file("qemu.log"))?;
                options.mcu_events = Some(q.events.clone());
                Some(q)
            }
        };
        let lock_path = socket.with_extension("lockstep");
        let pace = if args.fast {
            let l = Lockstep::bind(&lock_path, SIM_CLOCK_HZ)
                .with_context(|| format!("cannot bind the lockstep socket {}", lock_path.display()))?;
            options.lockstep = Some(lock_path.clone());
            Some(l)
        } else {
            None
        };
        let sim_args = options.args();
        let sim = SimChild::start(&sim_binary()?, &options, Some(&dir.file("sim.log")))?;
        Ok(Self {
            sim,
            pace,
            qemu,
            args: sim_args,
            socket,
            lock_path,
            mcu_link,
        })
    }

    /// The simulated rig's endpoints: its pty (QEMU's with --mcu qemu) and
    /// its camera socket, on the lockstep clock when fast.
    fn endpoints(&self, rig: &ResolvedRig) -> anyhow::Result<Endpoints<SerialLink>> {
        let port = self.qemu.as_ref().map_or(self.sim.device.clone(), |q| q.device.clone());
        let clock: tetherlab::clock::Clock = match &self.pace {
            Some(l) => l.clone(),
            None => WallClock::shared(),
        };
        let camera = CameraEndpoint::Socket(self.socket.clone());
        Ok(Endpoints {
            link: SerialLink::open_with(&port, rig.config.serial.baud, clock.clone())?,
            link_name: port.display().to_string(),
            camera: camera.opener(rig, clock),
            camera_name: camera.name(),
            // A lockstep run keeps every frame (the same in every run); a real-time one sheds.
            backlog: if self.pace.is_some() {
                Backlog::Block
            } else {
                Backlog::Shed
            },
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
    dir.replace("summary.json", &serde_json::to_string_pretty(&o.summary)?)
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
        println!(
            "aborted: {} camera frames and {} telemetry samples recorded up to the abort",
            s.camera.frames, s.reel.samples
        );
        bail!(
            "run aborted: {}; everything recorded is in {}",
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
