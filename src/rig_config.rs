//! The rig configuration file (`calibration/rig.example.toml` documents every
//! key): serial port, axes, table rate and ramp, clamp, camera, filter and the
//! safety limits. Paths inside are relative to the file's own directory.
//! Every invalid field is reported with the file, the field and what was expected.

use std::path::{Path, PathBuf};

use serde::{Deserialize, Serialize};

/// A rig configuration.
#[derive(Debug, Clone, PartialEq, Deserialize, Serialize)]
#[serde(deny_unknown_fields)]
pub struct RigConfig {
    /// The motion controller's serial device.
    pub serial: Serial,
    /// The reel axis.
    pub reel: Reel,
    /// The main shaft (table rotation).
    pub main_shaft: MainShaft,
    /// The optional slider (orbital radius R).
    #[serde(default)]
    pub slider: Slider,
    /// The subsatellite clamp servo.
    #[serde(default)]
    pub clamp: Clamp,
    /// The camera.
    pub camera: CameraConfig,
    /// The zero-phase filter of the final estimate.
    #[serde(default)]
    pub filter: FilterConfig,
    /// Safety limits.
    #[serde(default)]
    pub safety: Safety,
    /// Rig model parameters (TOML of `tetherlab simulate --params`); default: the paper's rig.
    #[serde(default)]
    pub model_params: Option<PathBuf>,
}

/// `[serial]`.
#[derive(Debug, Clone, PartialEq, Deserialize, Serialize)]
#[serde(deny_unknown_fields)]
pub struct Serial {
    /// Device path, e.g. `/dev/ttyACM0`.
    pub port: PathBuf,
    /// UART baud rate of the board (8N1); a USB CDC-ACM or a pty ignores it.
    #[serde(default = "default_baud")]
    pub baud: u32,
}

/// The firmware boards' UART speed (`firmware/README.md`): 250000 baud,
/// exact from the STM32F446's 45 MHz APB1 clock.
fn default_baud() -> u32 {
    250_000
}

/// `[reel]`.
#[derive(Debug, Clone, PartialEq, Deserialize, Serialize)]
#[serde(deny_unknown_fields)]
pub struct Reel {
    /// Steps per metre of tether-1.
    pub steps_per_m: f64,
    /// Largest speed [m/s].
    pub max_speed_mps: f64,
    /// Largest acceleration [m/s^2].
    pub max_accel_mps2: f64,
    /// Home the reel against its switch before each run: L1 [m] where the
    /// switch at the reel end opens. Reel position 0 is then there, and the
    /// climber is driven to the profile's start. Without it the operator
    /// places the climber at the profile's start by hand.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub home_switch_l1_m: Option<f64>,
    /// Homing speed [m/s].
    #[serde(default = "home_speed")]
    pub home_speed_mps: f64,
}

fn home_speed() -> f64 {
    0.02
}

/// `[main_shaft]`.
#[derive(Debug, Clone, PartialEq, Deserialize, Serialize)]
#[serde(deny_unknown_fields)]
pub struct MainShaft {
    /// Steps per table revolution.
    pub steps_per_rev: f64,
    /// Table rate omega [rad/s].
    pub omega_radps: f64,
    /// Spin-up ramp [s].
    pub spin_up_s: f64,
    /// Time at omega before the transit [s].
    pub settle_s: f64,
}

/// `[slider]`.
#[derive(Debug, Clone, PartialEq, Default, Deserialize, Serialize)]
#[serde(deny_unknown_fields, default)]
pub struct Slider {
    /// Fitted and used.
    pub enabled: bool,
    /// Steps per metre.
    pub steps_per_m: f64,
    /// Radius to move to before the run [m] (the model's R must be the same).
    pub r_m: f64,
    /// R [m] where the slider's home switch, at its inner end, opens.
    pub home_switch_r_m: f64,
    /// Homing and positioning speed [m/s].
    #[serde(default = "home_speed")]
    pub speed_mps: f64,
    /// Positioning acceleration [m/s^2].
    #[serde(default = "slider_accel")]
    pub accel_mps2: f64,
}

fn slider_accel() -> f64 {
    0.1
}

/// `[clamp]`.
#[derive(Debug, Clone, PartialEq, Deserialize, Serialize)]
#[serde(deny_unknown_fields, default)]
pub struct Clamp {
    /// Release this long before the transit starts [s].
    pub release_lead_s: f64,
}

impl Default for Clamp {
    fn default() -> Self {
        Self { release_lead_s: 0.05 }
    }
}

/// `[camera]`.
#[derive(Debug, Clone, PartialEq, Deserialize, Serialize)]
#[serde(deny_unknown_fields)]
pub struct CameraConfig {
    /// A device index (`0`) or a path/URL OpenCV opens.
    pub device: CameraDevice,
    /// Frame width [px].
    pub width_px: u32,
    /// Frame height [px].
    pub height_px: u32,
    /// Frames per second.
    pub fps: f64,
    /// Calibration file (schema: `calibration/README.md`).
    pub calibration: PathBuf,
}

/// A camera by index or by path/URL.
#[derive(Debug, Clone, PartialEq, Deserialize, Serialize)]
#[serde(untagged)]
pub enum CameraDevice {
    /// `/dev/videoN` as OpenCV's index N.
    Index(u32),
    /// A path or URL.
    Path(String),
}

impl CameraDevice {
    /// A command-line value: a whole number is an index, anything else a path or URL.
    pub fn parse(s: &str) -> Self {
        s.parse().map_or_else(|_| Self::Path(s.to_string()), Self::Index)
    }
}

/// `[filter]`.
#[derive(Debug, Clone, PartialEq, Deserialize, Serialize)]
#[serde(deny_unknown_fields, default)]
pub struct FilterConfig {
    /// Cutoff [Hz].
    pub cutoff_hz: f64,
    /// Butterworth order.
    pub order: usize,
}

impl Default for FilterConfig {
    fn default() -> Self {
        Self {
            cutoff_hz: 5.0,
            order: 4,
        }
    }
}

/// `[safety]`.
#[derive(Debug, Clone, PartialEq, Deserialize, Serialize)]
#[serde(deny_unknown_fields, default)]
pub struct Safety {
    /// Smallest reel-string tension [N].
    pub min_tension_n: f64,
    /// L1 must stay this far from both tether ends [m].
    pub reel_margin_m: f64,
    /// Orbits observed after the transit.
    pub observe_orbits: f64,
}

impl Default for Safety {
    fn default() -> Self {
        Self {
            min_tension_n: 0.0,
            reel_margin_m: 0.04,
            observe_orbits: 2.0,
        }
    }
}

/// A configuration that cannot be used.
#[derive(Debug, thiserror::Error)]
pub enum RigConfigError {
    /// Unreadable file.
    #[error("cannot read rig config {path}: {source}")]
    Io {
        /// The file.
        path: String,
        /// Why.
        source: std::io::Error,
    },
    /// Bad TOML, a missing or unknown key.
    #[error("rig config {path}: {message}")]
    Parse {
        /// The file.
        path: String,
        /// The parser's message (names the key and line).
        message: String,
    },
    /// A value out of range.
    #[error("rig config {path}: `{field}` = {value}: expected {expected}")]
    Invalid {
        /// The file.
        path: String,
        /// The field, e.g. `reel.steps_per_m`.
        field: &'static str,
        /// The value found.
        value: String,
        /// What was expected.
        expected: &'static str,
    },
}

impl RigConfig {
    /// Reads, checks, and resolves relative paths against the file's directory.
    pub fn load(path: &Path) -> Result<Self, RigConfigError> {
        let name = path.display().to_string();
        let text = std::fs::read_to_string(path).map_err(|source| RigConfigError::Io {
            path: name.clone(),
            source,
        })?;
        let mut cfg = Self::from_toml_str(&text, &name)?;
        let base = path.parent().unwrap_or(Path::new("."));
        cfg.camera.calibration = beside(base, &cfg.camera.calibration);
        cfg.model_params = cfg.model_params.as_ref().map(|p| beside(base, p));
        Ok(cfg)
    }

    /// Parses and checks TOML; `origin` names it in errors.
    pub fn from_toml_str(text: &str, origin: &str) -> Result<Self, RigConfigError> {
        let cfg: Self = toml::from_str(text).map_err(|e| RigConfigError::Parse {
            path: origin.into(),
            message: e.to_string(),
        })?;
        let checks = [
            Self::check_ranges,
            Self::check_filter,
            Self::check_slider,
            Self::check_reel_home,
            Self::check_io,
        ];
        for check in checks {
            check(&cfg).map_err(|(field, value, expected)| RigConfigError::Invalid {
                path: origin.into(),
                field,
                value: value.to_string(),
                expected,
            })?;
        }
        Ok(cfg)
    }

    /// The numbers that must be > 0, and those that must be >= 0.
    fn check_ranges(&self) -> Result<(), Bad> {
        let positive = [
            ("reel.steps_per_m", self.reel.steps_per_m),
            ("reel.max_speed_mps", self.reel.max_speed_mps),
            ("reel.max_accel_mps2", self.reel.max_accel_mps2),
            ("main_shaft.steps_per_rev", self.main_shaft.steps_per_rev),
            ("main_shaft.omega_radps", self.main_shaft.omega_radps),
            ("main_shaft.spin_up_s", self.main_shaft.spin_up_s),
            ("camera.fps", self.camera.fps),
            ("filter.cutoff_hz", self.filter.cutoff_hz),
            ("safety.reel_margin_m", self.safety.reel_margin_m),
        ];
        for (field, v) in positive {
            if !(v > 0.0 && v.is_finite()) {
                return Err((field, v, "a finite number > 0"));
            }
        }
        let non_negative = [
            ("main_shaft.settle_s", self.main_shaft.settle_s),
            ("clamp.release_lead_s", self.clamp.release_lead_s),
            ("safety.observe_orbits", self.safety.observe_orbits),
            ("safety.min_tension_n", self.safety.min_tension_n),
        ];
        for (field, v) in non_negative {
            if !(v >= 0.0 && v.is_finite()) {
                return Err((field, v, "a finite number >= 0"));
            }
        }
        Ok(())
    }

    fn check_filter(&self) -> Result<(), Bad> {
        if self.filter.cutoff_hz >= 0.5 * self.camera.fps {
            return Err((
                "filter.cutoff_hz",
                self.filter.cutoff_hz,
                "below half the camera's fps (the Nyquist frequency)",
            ));
        }
        if !(1..=12).contains(&self.filter.order) {
            return Err(("filter.order", self.filter.order as f64, "an order from 1 to 12"));
        }
        Ok(())
    }

    fn check_slider(&self) -> Result<(), Bad> {
        if !self.slider.enabled {
            return Ok(());
        }
        for (field, v) in [
            ("slider.steps_per_m", self.slider.steps_per_m),
            ("slider.r_m", self.slider.r_m),
            ("slider.speed_mps", self.slider.speed_mps),
            ("slider.accel_mps2", self.slider.accel_mps2),
        ] {
            if !(v > 0.0 && v.is_finite()) {
                return Err((field, v, "a finite number > 0 when the slider is enabled"));
            }
        }
        if !(self.slider.home_switch_r_m > 0.0 && self.slider.home_switch_r_m < self.slider.r_m) {
            return Err((
                "slider.home_switch_r_m",
                self.slider.home_switch_r_m,
                "the R of the slider's home switch, > 0 and below slider.r_m",
            ));
        }
        Ok(())
    }

    fn check_reel_home(&self) -> Result<(), Bad> {
        let Some(l) = self.reel.home_switch_l1_m else {
            return Ok(());
        };
        if !(l >= 0.0 && l.is_finite()) {
            return Err(("reel.home_switch_l1_m", l, "L1 >= 0 where the reel's home switch opens"));
        }
        if !(self.reel.home_speed_mps > 0.0 && self.reel.home_speed_mps <= self.reel.max_speed_mps) {
            return Err((
                "reel.home_speed_mps",
                self.reel.home_speed_mps,
                "a speed > 0 and at most reel.max_speed_mps",
            ));
        }
        Ok(())
    }

    fn check_io(&self) -> Result<(), Bad> {
        if !(1_200..=4_000_000).contains(&self.serial.baud) {
            return Err((
                "serial.baud",
                f64::from(self.serial.baud),
                "a baud rate from 1200 to 4000000",
            ));
        }
        if self.camera.width_px == 0 || self.camera.height_px == 0 {
            return Err(("camera.width_px", f64::from(self.camera.width_px), "an image size > 0"));
        }
        Ok(())
    }
}

/// A field out of range: its name, its value, and what was expected.
type Bad = (&'static str, f64, &'static str);

/// `p` relative to `base` unless it is absolute.
fn beside(base: &Path, p: &Path) -> PathBuf {
    if p.is_relative() {
        base.join(p)
    } else {
        p.to_path_buf()
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn example() -> String {
        std::fs::read_to_string(concat!(env!("CARGO_MANIFEST_DIR"), "/calibration/rig.example.toml")).expect("example")
    }

    #[test]
    fn example_loads_and_resolves_paths_beside_it() {
        let cfg = RigConfig::load(Path::new(concat!(
            env!("CARGO_MANIFEST_DIR"),
            "/calibration/rig.example.toml"
        )))
        .expect("valid");
        assert!(cfg.camera.calibration.ends_with("calibration/example.toml"));
        assert!(cfg.camera.calibration.exists(), "{}", cfg.camera.calibration.display());
        assert_eq!(cfg.camera.device, CameraDevice::Index(0));
        assert_eq!(cfg.serial.port, PathBuf::from("/dev/ttyACM0"));
    }

    #[test]
    fn every_invalid_field_is_named_with_what_was_expected() {
        let cases = [
            ("steps_per_m = 40000.0", "steps_per_m = -1.0", "reel.steps_per_m"),
            (
                "omega_radps = 1.0471975511965976",
                "omega_radps = 0.0",
                "main_shaft.omega_radps",
            ),
            ("cutoff_hz = 5.0", "cutoff_hz = 40.0", "filter.cutoff_hz"),
            ("observe_orbits = 2.0", "observe_orbits = -1.0", "safety.observe_orbits"),
            ("fps = 60.0", "fps = 0.0", "camera.fps"),
            ("baud = 250000", "baud = 12", "serial.baud"),
        ];
        for (from, to, field) in cases {
            let text = example();
            assert!(text.contains(from), "example lacks `{from}`");
            let err = RigConfig::from_toml_str(&text.replacen(from, to, 1), "rig.toml").expect_err(field);
            let msg = err.to_string();
            assert!(
                msg.contains("rig.toml") && msg.contains(field) && msg.contains("expected"),
                "{msg}"
            );
        }
        let err = RigConfig::from_toml_str(
            &example().replace("[serial]", "[serial]\nparity = \"even\""),
            "rig.toml",
        )
        .expect_err("unknown key");
        assert!(err.to_string().contains("parity"), "{err}");
        let err =
            RigConfig::from_toml_str(&example().replace("port = ", "# port = "), "rig.toml").expect_err("missing key");
        assert!(err.to_string().contains("port"), "{err}");
    }
}
