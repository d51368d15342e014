//! The simulated rig's fault options, defined once: `tetherlab dry-run`
//! and `tetherlab-sim` both flatten [`SimFaults`] into their command lines,
//! and a dry-run hands them to the simulator through [`SimFaults::args`],
//! which derives every flag from the field names by clap's own rule, so no
//! list of flags is kept by hand anywhere.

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

impl SimFaults {
    /// `tetherlab-sim` flags `[--flag, value]` for the options that are set.
    pub fn args(&self) -> Vec<[String; 2]> {
        let Ok(serde_json::Value::Object(fields)) = serde_json::to_value(self) else {
            return Vec::new();
        };
        fields
            .into_iter()
            .filter(|(_, v)| !v.is_null())
            .map(|(k, v)| {
                let value = v.as_str().map_or_else(|| v.to_string(), str::to_string);
                [format!("--{}", k.replace('_', "-")), value]
            })
            .collect()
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
