//! The simulated rig's options, defined once: `tetherlab-sim` parses
//! [`SimOptions`] (its rig, camera and pacing, and the [`SimFaults`] that
//! `tetherlab dry-run` also takes on its own command line), and a dry-run
//! hands them to the simulator through [`SimOptions::args`], which derives
//! every flag from the field names by clap's own rule, so no list of flags
//! is kept by hand anywhere.

use serde::{Deserialize, Serialize};

/// Fault injection in the simulated rig; every option off when absent.
#[derive(Debug, Clone, Default, PartialEq, clap::Args, Serialize, Deserialize)]
pub struct SimFaults {
    /// Probability that a byte on the serial link is corrupted, each direction.
    #[arg(long)]
    pub sim_corrupt_rate: Option<f64>,
    /// Probability that a serial frame is dropped, each direction.
    #[arg(long)]
    pub sim_drop_rate: Option<f64>,
    /// Added one-way serial latency [ms].
    #[arg(long)]
    pub sim_latency_ms: Option<f64>,
    /// Extra uniform serial latency up to this [ms].
    #[arg(long)]
    pub sim_jitter_ms: Option<f64>,
    /// Pull the serial cable at this MCU time [s after the simulator starts].
    #[arg(long)]
    pub sim_disconnect_at_s: Option<f64>,
    /// Reboot the MCU at this MCU time [s].
    #[arg(long)]
    pub sim_reset_at_s: Option<f64>,
    /// Probability that a reel step stalls.
    #[arg(long)]
    pub sim_stall_rate: Option<f64>,
    /// Press the e-stop button at this MCU time [s] (and keep it pressed).
    #[arg(long)]
    pub sim_estop_at_s: Option<f64>,
    /// Probability that a camera frame is dropped.
    #[arg(long)]
    pub sim_drop_frame_rate: Option<f64>,
    /// Seed of the simulator's fault generator (default 1).
    #[arg(long)]
    pub sim_seed: Option<u64>,
    /// A misaligned clamp: th1 held (and released) at this angle [rad].
    #[arg(long, allow_negative_numbers = true)]
    pub sim_release_theta1_rad: Option<f64>,
    /// A misaligned clamp: th2 held (and released) at this angle [rad].
    #[arg(long, allow_negative_numbers = true)]
    pub sim_release_theta2_rad: Option<f64>,
    /// The simulated rig's own physics (a `--params` TOML) when it differs
    /// from the model the run predicts with: model error, for identification.
    #[arg(long)]
    pub sim_params: Option<std::path::PathBuf>,
}

/// `tetherlab-sim`'s options: the simulated rig, its camera and its pacing.
#[derive(Debug, Clone, PartialEq, clap::Args, Serialize, Deserialize)]
pub struct SimOptions {
    /// Link faults and model error.
    #[command(flatten)]
    #[serde(flatten)]
    pub faults: SimFaults,
    /// Data frames the MCU buffers (its advertised receive window, 1 to 16).
    #[arg(long, default_value_t = 16)]
    pub receive_window: u8,
    /// The MCU is external (the firmware in QEMU): read its pin events from
    /// this serial device instead of running the core here; no pty of its own.
    #[arg(long)]
    pub mcu_events: Option<std::path::PathBuf>,
    /// With --mcu-events: the external MCU's clock [Hz] (QEMU's mps2-an386 board: 25 MHz).
    #[arg(long, default_value_t = 25_000_000)]
    pub mcu_clock_hz: u32,
    /// Fast mode: run the MCU clock this many times faster than real time.
    #[arg(long)]
    pub sim_time_scale: Option<f64>,
    /// Stop after this many seconds (default: run until killed).
    #[arg(long)]
    pub seconds: Option<f64>,
    /// Where the operator placed the climber: L1 at reel position 0 [m]. Turns the physics on.
    #[arg(long)]
    pub l1_start_m: Option<f64>,
    /// Rig model parameters (a `tetherlab simulate --params` TOML); default: the paper's rig.
    #[arg(long)]
    pub params: Option<std::path::PathBuf>,
    /// Reel steps per metre of the emulated MCU.
    #[arg(long, default_value_t = 40_000.0)]
    pub reel_steps_per_m: f32,
    /// Main-shaft steps per revolution of the emulated MCU.
    #[arg(long, default_value_t = 32_000.0)]
    pub shaft_steps_per_rev: f32,
    /// The reel's home switch: closed at L1 at or below this [m] (needs --l1-start-m).
    #[arg(long)]
    pub reel_home_l1_m: Option<f64>,
    /// Fit a slider axis of this many steps per metre (it sets the physics' R).
    #[arg(long)]
    pub slider_steps_per_m: Option<f32>,
    /// R where the slider is when the simulator starts [m] (with --slider-steps-per-m).
    #[arg(long, requires = "slider_steps_per_m")]
    pub slider_start_r_m: Option<f64>,
    /// The slider's home switch: closed at R at or below this [m].
    #[arg(long, requires = "slider_steps_per_m")]
    pub slider_home_r_m: Option<f64>,
    /// Serve the synthetic camera on this Unix socket (needs --l1-start-m and --calibration).
    #[arg(long)]
    pub camera_socket: Option<std::path::PathBuf>,
    /// Calibration the camera renders through (schema: calibration/README.md).
    #[arg(long)]
    pub calibration: Option<std::path::PathBuf>,
    /// Camera frames per second (MCU clock).
    #[arg(long, default_value_t = 30.0)]
    pub camera_fps: f64,
    /// JPEG quality of the streamed frames.
    #[arg(long, default_value_t = 90)]
    pub jpeg_quality: i32,
    /// Lockstep with the host on this socket path (`tetherlab::lockstep`): the
    /// MCU clock runs at --sim-time-scale but never past the horizon the host grants.
    #[arg(long, requires = "sim_time_scale")]
    pub lockstep: Option<std::path::PathBuf>,
    /// Keep the MCU's view of the link (host silences, shutdowns) in this JSON file, rewritten every 0.2 s.
    #[arg(long)]
    pub report: Option<std::path::PathBuf>,
}

/// The same defaults as the command line's.
impl Default for SimOptions {
    fn default() -> Self {
        Self {
            faults: SimFaults::default(),
            receive_window: 16,
            mcu_events: None,
            mcu_clock_hz: 25_000_000,
            sim_time_scale: None,
            seconds: None,
            l1_start_m: None,
            params: None,
            reel_steps_per_m: 40_000.0,
            shaft_steps_per_rev: 32_000.0,
            reel_home_l1_m: None,
            slider_steps_per_m: None,
            slider_start_r_m: None,
            slider_home_r_m: None,
            camera_socket: None,
            calibration: None,
            camera_fps: 30.0,
            jpeg_quality: 90,
            lockstep: None,
            report: None,
        }
    }
}

impl SimOptions {
    /// `tetherlab-sim` flags `[--flag, value]` for the options that differ from their defaults.
    pub fn args(&self) -> Vec<[String; 2]> {
        flags(self, &Self::default())
    }
}

/// `[--flag, value]` for every field of `options` that is set and differs
/// from `defaults`, named by clap's rule (`field_name` is `--field-name`).
fn flags<T: Serialize>(options: &T, defaults: &T) -> Vec<[String; 2]> {
    let (Ok(serde_json::Value::Object(fields)), Ok(serde_json::Value::Object(base))) =
        (serde_json::to_value(options), serde_json::to_value(defaults))
    else {
        return Vec::new();
    };
    fields
        .into_iter()
        .filter(|(k, v)| !v.is_null() && base.get(k) != Some(v))
        .map(|(k, v)| {
            let value = v.as_str().map_or_else(|| v.to_string(), str::to_string);
            [format!("--{}", k.replace('_', "-")), value]
        })
        .collect()
}

impl SimFaults {
    /// `tetherlab-sim` flags `[--flag, value]` for the options that are set.
    pub fn args(&self) -> Vec<[String; 2]> {
        flags(self, &Self::default())
    }

    /// None set.
    pub fn is_empty(&self) -> bool {
        self.args().is_empty()
    }

    /// Checks the probabilities and times; the error names the flag.
    pub fn validate(&self) -> Result<(), String> {
        for (name, p) in [
            ("--sim-corrupt-rate", self.sim_corrupt_rate),
            ("--sim-drop-rate", self.sim_drop_rate),
            ("--sim-stall-rate", self.sim_stall_rate),
            ("--sim-drop-frame-rate", self.sim_drop_frame_rate),
        ] {
            if let Some(p) = p.filter(|p| !(0.0..=1.0).contains(p)) {
                return Err(format!("{name} must be a probability in [0, 1], got {p}"));
            }
        }
        for (name, a) in [
            ("--sim-release-theta1-rad", self.sim_release_theta1_rad),
            ("--sim-release-theta2-rad", self.sim_release_theta2_rad),
        ] {
            if let Some(a) = a.filter(|a| !(a.is_finite() && a.abs() < 0.5)) {
                return Err(format!("{name} must be an angle under 0.5 rad, got {a}"));
            }
        }
        for (name, x) in [
            ("--sim-latency-ms", self.sim_latency_ms),
            ("--sim-jitter-ms", self.sim_jitter_ms),
            ("--sim-disconnect-at-s", self.sim_disconnect_at_s),
            ("--sim-reset-at-s", self.sim_reset_at_s),
            ("--sim-estop-at-s", self.sim_estop_at_s),
        ] {
            if let Some(x) = x.filter(|x| !(x.is_finite() && *x >= 0.0)) {
                return Err(format!("{name} must be a finite number >= 0, got {x}"));
            }
        }
        Ok(())
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use clap::Parser;

    #[derive(Debug, Parser)]
    struct Cli {
        #[command(flatten)]
        faults: SimFaults,
    }

    #[test]
    fn every_option_survives_the_trip_through_the_simulators_command_line() {
        let f = SimFaults {
            sim_corrupt_rate: Some(0.01),
            sim_drop_rate: Some(0.002),
            sim_latency_ms: Some(3.5),
            sim_jitter_ms: Some(1.0),
            sim_disconnect_at_s: Some(5.0),
            sim_reset_at_s: Some(6.0),
            sim_stall_rate: Some(1e-4),
            sim_estop_at_s: Some(7.25),
            sim_drop_frame_rate: Some(0.05),
            sim_seed: Some(42),
            sim_release_theta1_rad: Some(0.03),
            sim_release_theta2_rad: Some(-0.03),
            sim_params: Some("/tmp/a b.toml".into()),
        };
        let argv: Vec<String> = std::iter::once("sim".to_string())
            .chain(f.args().into_iter().flatten())
            .collect();
        let back = Cli::try_parse_from(argv).expect("the simulator parses what the dry-run passes");
        assert_eq!(back.faults, f);
        assert!(SimFaults::default().is_empty());
        assert!(SimFaults {
            sim_drop_rate: Some(1.5),
            ..SimFaults::default()
        }
        .validate()
        .is_err_and(|e| e.contains("--sim-drop-rate")));
    }
}
