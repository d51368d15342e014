//! The rig an experiment runs on, resolved: its configuration (a file or the
//! built-in paper rig), the calibration it names, the model used for
//! predictions, and the stream settings and limits derived from them. Every
//! inconsistency is reported with the file, the field and what was expected.

use std::path::{Path, PathBuf};

use anyhow::{bail, Context};

use crate::check::Limits;
use crate::dynamics::ModelParams;
use crate::link::session::StreamConfig;
use crate::rig_config::RigConfig;
use crate::vision::Calibration;

/// The built-in paper rig (`calibration/paper-rig.toml`).
pub const PAPER_RIG_TOML: &str = include_str!("../../calibration/paper-rig.toml");
/// Its camera calibration (`calibration/paper-camera.toml`).
pub const PAPER_CAMERA_TOML: &str = include_str!("../../calibration/paper-camera.toml");

/// A rig ready to run on.
#[derive(Debug, Clone)]
pub struct ResolvedRig {
    /// The configuration.
    pub config: RigConfig,
    /// Where it came from (a path, or "built-in paper rig").
    pub origin: String,
    /// Its exact text.
    pub config_text: String,
    /// The camera calibration.
    pub calibration: Calibration,
    /// Its exact text.
    pub calibration_text: String,
    /// Where the calibration came from.
    pub calibration_origin: String,
    /// Model parameters for predictions (the rig model).
    pub params: ModelParams,
}

impl ResolvedRig {
    /// Loads `path`, or the built-in paper rig.
    pub fn load(path: Option<&Path>) -> anyhow::Result<Self> {
        let (config, origin, config_text, cal_text, cal_origin) = match path {
            Some(p) => {
                let config = RigConfig::load(p)?;
                let text = std::fs::read_to_string(p).with_context(|| format!("cannot read {}", p.display()))?;
                let cal = &config.camera.calibration;
                let cal_text = std::fs::read_to_string(cal).with_context(|| {
                    format!(
                        "{}: `camera.calibration` = {}: cannot read it",
                        p.display(),
                        cal.display()
                    )
                })?;
                let cal_origin = cal.display().to_string();
                (config, p.display().to_string(), text, cal_text, cal_origin)
            }
            None => {
                let config = RigConfig::from_toml_str(PAPER_RIG_TOML, "built-in paper rig")?;
                (
                    config,
                    "built-in paper rig (calibration/paper-rig.toml)".into(),
                    PAPER_RIG_TOML.into(),
                    PAPER_CAMERA_TOML.into(),
                    "built-in (calibration/paper-camera.toml)".into(),
                )
            }
        };
        let calibration = Calibration::from_toml_str(&cal_text, &cal_origin)?;
        let params = match &config.model_params {
            Some(p) => ModelParams::load(p)?,
            None => ModelParams::preset("rig-paper").context("preset")?,
        };
        let rig = Self {
            config,
            origin,
            config_text,
            calibration,
            calibration_text: cal_text,
            calibration_origin: cal_origin,
            params,
        };
        rig.check()?;
        Ok(rig)
    }

    /// The same rig predicted with the model of parameter file `path` (a
    /// `--params` TOML, such as `tetherlab identify` writes) instead of its
    /// `model_params`.
    pub fn with_params(mut self, path: &Path) -> anyhow::Result<Self> {
        self.params = ModelParams::load(path)?;
        self.config.model_params = Some(path.to_path_buf());
        self.check()?;
        Ok(self)
    }

    /// Cross-checks: calibration size, model kind and table rate.
    fn check(&self) -> anyhow::Result<()> {
        let (c, cam) = (&self.config.camera, &self.calibration.camera);
        if (c.width_px, c.height_px) != (cam.width_px, cam.height_px) {
            bail!(
                "{}: `camera.width_px` x `camera.height_px` = {}x{}: expected the calibration's {}x{} ({})",
                self.origin,
                c.width_px,
                c.height_px,
                cam.width_px,
                cam.height_px,
                self.calibration_origin
            );
        }
        let ModelParams::Rig(p) = &self.params else {
            bail!(
                "{}: `model_params` must describe the rig (model = \"rig\"), not the orbit",
                self.origin
            );
        };
        let w = self.config.main_shaft.omega_radps;
        if (w / p.omega_radps - 1.0).abs() > 1e-9 {
            bail!(
                "{}: `main_shaft.omega_radps` = {w}: expected the model's omega_radps = {} (set `model_params` to a file with the same rate)",
                self.origin,
                p.omega_radps
            );
        }
        Ok(())
    }

    /// Total tether length L [m].
    pub fn l_m(&self) -> f64 {
        match &self.params {
            ModelParams::Rig(p) => p.l_m,
            ModelParams::Orbit(p) => p.l_m,
        }
    }

    /// One emulated orbit [s].
    pub fn orbit_period_s(&self) -> f64 {
        std::f64::consts::TAU / self.config.main_shaft.omega_radps
    }

    /// Observation after the transit [s].
    pub fn observe_s(&self) -> f64 {
        self.config.safety.observe_orbits * self.orbit_period_s()
    }

    /// The stream settings for this rig.
    pub fn stream_config(&self) -> StreamConfig {
        let m = &self.config.main_shaft;
        StreamConfig {
            omega_radps: m.omega_radps,
            spin_up_s: m.spin_up_s,
            settle_s: m.settle_s,
            observe_s: self.observe_s(),
            release_lead_s: self.config.clamp.release_lead_s,
            ..StreamConfig::default()
        }
    }

    /// The limits a profile must meet before it is streamed.
    pub fn limits(&self) -> Limits {
        Limits {
            margin_m: self.config.safety.reel_margin_m,
            max_speed_mps: Some(self.config.reel.max_speed_mps),
            max_accel_mps2: Some(self.config.reel.max_accel_mps2),
            min_tension_n: Some(self.config.safety.min_tension_n),
            min_tension2_n: 0.0,
        }
    }

    /// The serial port named in the config.
    pub fn port(&self) -> PathBuf {
        self.config.serial.port.clone()
    }
}
