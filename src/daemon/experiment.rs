//! The parts of an experiment before any motion: the profile and limit
//! checks (state 2), `run.toml` and `commanded.csv`.

use std::fmt::Write as _;
use std::path::Path;

use anyhow::bail;
use firmware_protocol::message::Axis;
use serde::Serialize;

use super::rig::ResolvedRig;
use super::rundir::{sha256_hex, RunDir};
use crate::check::{check_profile, CHECK_SAMPLES};
use crate::csv_rows::run::CommandedRow;
use crate::dynamics::Model;
use crate::link::scale::AxisScale;
use crate::link::session::{shaft_motion, McuInfo, StreamConfig};
use crate::profile::Profile;
use crate::rig_config::RigConfig;

/// Checks the profile against the rig's limits and the controller's axes;
/// every problem names its source, the field and what was expected.
pub fn verify(rig: &ResolvedRig, info: &McuInfo, profile_path: &Path, profile: &dyn Profile) -> anyhow::Result<()> {
    let model = Model::new(&rig.params);
    let (violations, _) = check_profile(&model, profile, &rig.limits(), CHECK_SAMPLES)?;
    if !violations.is_empty() {
        let mut msg = format!(
            "{}: the profile breaks the limits of {}:",
            profile_path.display(),
            rig.origin
        );
        for v in &violations {
            let _ = write!(
                msg,
                "\n  - {} = {:.6} at t = {:.3} s (from {:.3} s to {:.3} s): expected within the limit {}",
                v.quantity, v.worst_value, v.t_worst_s, v.t_start_s, v.t_end_s, v.limit
            );
        }
        bail!(msg);
    }
    if let Some(m) = steps_per_unit(rig, info).into_iter().find(StepsPerUnit::disagrees) {
        bail!(
            "{}: `{}` = {}: expected the motion controller's {} (its Identify reply)",
            rig.origin,
            m.field,
            m.configured,
            m.mcu
        );
    }
    let slider = &rig.config.slider;
    if slider.enabled {
        let caps = info.axes[Axis::Slider];
        if !caps.present {
            bail!(
                "{}: `slider.enabled` = true: the motion controller has no slider axis (its Identify reply)",
                rig.origin
            );
        }
        if (slider.steps_per_m / f64::from(caps.steps_per_unit) - 1.0).abs() > 1e-6 {
            bail!(
                "{}: `slider.steps_per_m` = {}: expected the motion controller's {} (its Identify reply)",
                rig.origin,
                slider.steps_per_m,
                caps.steps_per_unit
            );
        }
        if (slider.r_m - model.r_m).abs() > 1e-4 {
            bail!(
                "{}: `slider.r_m` = {} m but the model's R is {} m: the predictions would be for another rig (set r_m in model_params)",
                rig.origin,
                slider.r_m,
                model.r_m
            );
        }
    }
    Ok(())
}

/// One axis's steps per unit in the rig config against the motion controller's `Identify`.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct StepsPerUnit {
    /// The config field.
    pub field: &'static str,
    /// Its value.
    pub configured: f64,
    /// The controller's.
    pub mcu: f64,
}

impl StepsPerUnit {
    /// More than a part in a million apart.
    pub fn disagrees(&self) -> bool {
        (self.configured / self.mcu - 1.0).abs() > 1e-6
    }
}

/// The reel's and the main shaft's steps per unit, config against controller.
pub fn steps_per_unit(rig: &ResolvedRig, info: &McuInfo) -> [StepsPerUnit; 2] {
    let cfg = &rig.config;
    [
        ("reel.steps_per_m", cfg.reel.steps_per_m, Axis::Reel),
        (
            "main_shaft.steps_per_rev",
            cfg.main_shaft.steps_per_rev,
            Axis::MainShaft,
        ),
    ]
    .map(|(field, configured, axis)| StepsPerUnit {
        field,
        configured,
        mcu: f64::from(info.axes[axis].steps_per_unit),
    })
}

/// `commanded.csv`: the planned motion on the run's time axis (seconds from
/// the transit start; the spin-up starts at `-(spin_up_s + settle_s)`), every 10 ms.
pub fn write_commanded(
    dir: &RunDir,
    profile: &dyn Profile,
    cfg: &StreamConfig,
    reel: &AxisScale,
) -> anyhow::Result<()> {
    let tf = profile.duration_s();
    let shaft = shaft_motion(cfg, tf);
    let t0 = -(shaft.ramp_s + cfg.settle_s);
    let n = ((shaft.duration_s()) / 0.01).ceil() as usize;
    let rows = (0..=n).map(|k| {
        let t = t0 + 0.01 * k as f64;
        let p = profile.at(t.clamp(0.0, tf));
        CommandedRow {
            t_s: (t * 1e4).round() / 1e4,
            l1_m: p.l1_m,
            l1dot_mps: if (0.0..=tf).contains(&t) { p.l1dot_mps } else { 0.0 },
            reel_steps: reel.steps(p.l1_m),
            shaft_rad: shaft.angle_rad(t - t0),
            shaft_radps: shaft.rate_radps(t - t0),
        }
    });
    dir.write("commanded.csv", &crate::csv_rows::text(rows)?)
}

#[derive(Serialize)]
struct RunToml<'a> {
    run: RunSection<'a>,
    profile: ProfileSection,
    calibration: CalibrationSection<'a>,
    config: ConfigSection<'a>,
    tracking: TrackingSection,
    placement: PlacementSection,
    #[serde(skip_serializing_if = "Vec::is_empty")]
    simulator: Vec<[String; 2]>,
}

/// How the rig was placed before the run: where reel position 0 is, and R.
#[derive(Debug, Serialize)]
struct PlacementSection {
    /// `homed` (against the reel's switch) or `by-hand` (the operator put
    /// the climber at the profile's start).
    reel_zero: &'static str,
    /// L1 at reel position 0 [m].
    reel_zero_l1_m: f64,
    /// `homed` (against its switch, then moved to R) or `not-driven`.
    slider: &'static str,
    /// The R the run used [m], when the slider set it.
    #[serde(skip_serializing_if = "Option::is_none")]
    r_m: Option<f64>,
}

/// How the run tracked and filtered its camera: what `tetherlab replay
/// RUN_DIR` needs to reproduce `tracking.csv` exactly.
#[derive(Debug, Clone, PartialEq, Serialize, serde::Deserialize)]
pub struct TrackingSection {
    /// The recording (pass-through MJPEG AVI).
    pub video: String,
    /// Its frame times `frame,t_s` [s of run time].
    pub frame_times: String,
    /// The calibration used.
    pub calibration: String,
    /// Total tether length the tracker gates marker pairs with [m].
    pub tether_m: f64,
    /// Zero-phase Butterworth cutoff [Hz].
    pub filter_cutoff_hz: f64,
    /// Its order.
    pub filter_order: usize,
}

#[derive(Serialize)]
struct RunSection<'a> {
    name: &'a str,
    kind: &'a str,
    started_utc: String,
    tetherlab_version: &'a str,
    protocol_version: u16,
    /// The controller's, from its `Identify` (absent when it never answered).
    #[serde(skip_serializing_if = "Option::is_none")]
    firmware_version: Option<u16>,
    #[serde(skip_serializing_if = "Option::is_none")]
    mcu_clock_hz: Option<u32>,
    serial_port: String,
    camera: &'a str,
}

#[derive(Serialize)]
struct ProfileSection {
    source: String,
    file: &'static str,
    sha256: String,
    duration_s: f64,
    l1_start_m: f64,
    l1_end_m: f64,
}

#[derive(Serialize)]
struct CalibrationSection<'a> {
    source: &'a str,
    file: &'static str,
    sha256: String,
}

#[derive(Serialize)]
struct ConfigSection<'a> {
    source: &'a str,
    resolved: &'a RigConfig,
}

/// What `run.toml` records besides the rig.
#[derive(Debug)]
pub struct RunMeta<'a> {
    /// Run name.
    pub name: &'a str,
    /// `run` or `dry-run`.
    pub kind: &'a str,
    /// The motion controller used (its serial device).
    pub port: &'a str,
    /// Camera used.
    pub camera: &'a str,
    /// Simulator settings `(key, value)` of a dry-run.
    pub simulator: Vec<[String; 2]>,
}

/// Writes the run's record of `req` (`run.toml`, `profile.csv`): first as
/// it starts, without the controller's identity (`info` None), so a run that
/// never reaches its controller keeps it; again once the controller answered.
pub fn record_request(
    req: &super::RunRequest,
    dir: &RunDir,
    (port, camera): (&str, &str),
    info: Option<&McuInfo>,
) -> anyhow::Result<()> {
    let meta = RunMeta {
        name: &req.name,
        kind: req.kind(),
        port,
        camera,
        simulator: req.simulator.clone(),
    };
    write_run_toml(dir, meta, &req.rig, info, &req.profile_path, &req.profile)
}

/// Writes `run.toml`, and copies the profile into `profile.csv`.
pub fn write_run_toml(
    dir: &RunDir,
    meta: RunMeta,
    rig: &ResolvedRig,
    info: Option<&McuInfo>,
    profile_path: &Path,
    profile: &dyn Profile,
) -> anyhow::Result<()> {
    let bytes =
        std::fs::read(profile_path).map_err(|e| anyhow::anyhow!("cannot read {}: {e}", profile_path.display()))?;
    std::fs::write(dir.file("profile.csv"), &bytes)?;
    let doc = RunToml {
        run: RunSection {
            name: meta.name,
            kind: meta.kind,
            started_utc: crate::clock::utc_now_rfc3339(),
            tetherlab_version: env!("CARGO_PKG_VERSION"),
            protocol_version: firmware_protocol::PROTOCOL_VERSION,
            firmware_version: info.map(|i| i.firmware_version),
            mcu_clock_hz: info.map(|i| i.clock_hz),
            serial_port: meta.port.to_string(),
            camera: meta.camera,
        },
        profile: ProfileSection {
            source: profile_path.display().to_string(),
            file: "profile.csv",
            sha256: sha256_hex(&bytes),
            duration_s: profile.duration_s(),
            l1_start_m: profile.at(0.0).l1_m,
            l1_end_m: profile.at(profile.duration_s()).l1_m,
        },
        calibration: CalibrationSection {
            source: &rig.calibration_origin,
            file: "calibration.toml",
            sha256: sha256_hex(rig.calibration_text.as_bytes()),
        },
        config: ConfigSection {
            source: &rig.origin,
            resolved: &rig.config,
        },
        tracking: TrackingSection {
            video: "video.avi".into(),
            frame_times: "frame_times.csv".into(),
            calibration: "calibration.toml".into(),
            tether_m: rig.l_m(),
            filter_cutoff_hz: rig.config.filter.cutoff_hz,
            filter_order: rig.config.filter.order,
        },
        placement: PlacementSection {
            reel_zero: if rig.config.reel.home_switch_l1_m.is_some() {
                "homed"
            } else {
                "by-hand"
            },
            reel_zero_l1_m: rig.config.reel.home_switch_l1_m.unwrap_or(profile.at(0.0).l1_m),
            slider: if rig.config.slider.enabled {
                "homed"
            } else {
                "not-driven"
            },
            r_m: rig.config.slider.enabled.then_some(rig.config.slider.r_m),
        },
        simulator: meta.simulator,
    };
    dir.write("run.toml", &toml::to_string(&doc)?)
}
