//! Physical parameters of the two models, loadable from TOML.
//!
//! Every struct defaults to the paper's values (`orbit-paper`, `rig-paper`),
//! so a TOML file only names what it changes:
//!
//! ```toml
//! model = "rig"
//! phi_deg = 12.1877
//! damping_ratio = 0.0
//! ```

use std::path::Path;

use serde::{Deserialize, Serialize};

/// Parameters of the orbiting TSS (model A). SI units throughout.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct OrbitParams {
    /// Gravitational parameter of the Earth [m^3/s^2].
    pub mu_m3ps2: f64,
    /// Orbital radius of the mother ship [m].
    pub r_m: f64,
    /// Total tether length L [m].
    pub l_m: f64,
    /// Climber mass m1 [kg].
    pub m1_kg: f64,
    /// Subsatellite mass m2 [kg].
    pub m2_kg: f64,
    /// End margin e [m]: a transit runs between L1 = e and L1 = L - e.
    pub e_m: f64,
}

/// Parameters of the inclined turntable rig (model B). SI units throughout.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct RigParams {
    /// Climber puck mass m1 [kg].
    pub m1_kg: f64,
    /// Subsatellite puck mass m2 [kg].
    pub m2_kg: f64,
    /// Total tether length L [m].
    pub l_m: f64,
    /// End margin e [m].
    pub e_m: f64,
    /// Distance from the main shaft to the reel, along the table [m].
    pub r_m: f64,
    /// Table rotation rate omega [rad/s]; one "orbit" is 2 pi / omega.
    pub omega_radps: f64,
    /// Gravitational acceleration [m/s^2].
    pub g_mps2: f64,
    /// Table inclination phi [deg].
    pub phi_deg: f64,
    /// Damping ratio zeta of the hanging pendulum of length L on the
    /// non-rotating table; the drag coefficient is c = 2 zeta sqrt(g sin phi / L).
    pub damping_ratio: f64,
    /// Largest reel speed |L1dot| the reel stepper can follow [m/s].
    pub reel_max_speed_mps: f64,
    /// Largest reel acceleration |L1ddot| [m/s^2].
    pub reel_max_accel_mps2: f64,
    /// Smallest reel-string tension T [N]: the string can only pull.
    pub min_tension_n: f64,
}

/// Either model's parameters, as read from a file with a `model` key.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(tag = "model", rename_all = "lowercase")]
pub enum ModelParams {
    /// Model A: the orbit.
    Orbit(OrbitParams),
    /// Model B: the turntable rig.
    Rig(RigParams),
}

/// A parameter file that cannot be used.
#[derive(Debug, thiserror::Error)]
pub enum ParamError {
    /// The file could not be read.
    #[error("cannot read parameter file {path}: {source}")]
    Io {
        /// The file.
        path: String,
        /// Why.
        source: std::io::Error,
    },
    /// The TOML did not parse or had unknown or mistyped keys.
    #[error("parameter file {path}: {message}")]
    Toml {
        /// The file.
        path: String,
        /// The parser's message, with line and column.
        message: String,
    },
    /// A value is out of its physical range.
    #[error("parameter `{field}` = {value}: {expected}")]
    Invalid {
        /// The field's name as in the TOML.
        field: &'static str,
        /// The value found.
        value: f64,
        /// What was expected.
        expected: &'static str,
    },
}

impl Default for OrbitParams {
    /// The paper's orbit (`orbit-paper`).
    fn default() -> Self {
        Self {
            mu_m3ps2: 3.98613e14,
            r_m: 6.6e6,
            l_m: 1.0e5,
            m1_kg: 1000.0,
            m2_kg: 1000.0,
            e_m: 1.0e4,
        }
    }
}

impl Default for RigParams {
    /// The paper's rig at phi = 12 deg with its measured friction (`rig-paper`).
    fn default() -> Self {
        Self {
            m1_kg: 0.090,
            m2_kg: 0.090,
            l_m: 0.40,
            e_m: 0.04,
            r_m: 0.70,
            omega_radps: std::f64::consts::PI / 3.0,
            g_mps2: 9.8,
            phi_deg: 12.0,
            damping_ratio: 0.0197,
            reel_max_speed_mps: 0.30,
            reel_max_accel_mps2: 2.0,
            min_tension_n: 0.0,
        }
    }
}

impl RigParams {
    /// Viscous drag coefficient c [1/s] from the damping ratio (physics.md section 6).
    pub fn drag_per_s(&self) -> f64 {
        2.0 * self.damping_ratio * (self.g_mps2 * self.phi_deg.to_radians().sin() / self.l_m).sqrt()
    }
}

impl ModelParams {
    /// A built-in preset by name: `orbit-paper` or `rig-paper`.
    pub fn preset(name: &str) -> Option<Self> {
        match name {
            "orbit-paper" => Some(Self::Orbit(OrbitParams::default())),
            "rig-paper" => Some(Self::Rig(RigParams::default())),
            _ => None,
        }
    }

    /// Parses TOML text; `origin` names the source in error messages.
    pub fn from_toml_str(text: &str, origin: &str) -> Result<Self, ParamError> {
        let params: Self = toml::from_str(text).map_err(|e| ParamError::Toml {
            path: origin.to_owned(),
            message: e.to_string(),
        })?;
        params.validate()?;
        Ok(params)
    }

    /// Reads and validates a parameter file.
    pub fn load(path: &Path) -> Result<Self, ParamError> {
        let text = std::fs::read_to_string(path).map_err(|source| ParamError::Io {
            path: path.display().to_string(),
            source,
        })?;
        Self::from_toml_str(&text, &path.display().to_string())
    }

    /// Checks physical ranges, naming the first offending field.
    pub fn validate(&self) -> Result<(), ParamError> {
        let (m1, m2, l, e, r) = match self {
            Self::Orbit(p) => {
                positive("mu_m3ps2", p.mu_m3ps2)?;
                (p.m1_kg, p.m2_kg, p.l_m, p.e_m, p.r_m)
            }
            Self::Rig(p) => {
                positive("omega_radps", p.omega_radps)?;
                positive("g_mps2", p.g_mps2)?;
                check(
                    "phi_deg",
                    p.phi_deg,
                    p.phi_deg > 0.0 && p.phi_deg < 90.0,
                    "expected 0 < phi_deg < 90",
                )?;
                check(
                    "damping_ratio",
                    p.damping_ratio,
                    p.damping_ratio >= 0.0 && p.damping_ratio.is_finite(),
                    "expected a finite value >= 0",
                )?;
                positive("reel_max_speed_mps", p.reel_max_speed_mps)?;
                positive("reel_max_accel_mps2", p.reel_max_accel_mps2)?;
                check(
                    "min_tension_n",
                    p.min_tension_n,
                    p.min_tension_n.is_finite(),
                    "expected a finite value",
                )?;
                (p.m1_kg, p.m2_kg, p.l_m, p.e_m, p.r_m)
            }
        };
        positive("m1_kg", m1)?;
        positive("m2_kg", m2)?;
        positive("l_m", l)?;
        check("e_m", e, e > 0.0 && e < 0.5 * l, "expected 0 < e_m < l_m / 2")?;
        check(
            "r_m",
            r,
            r > l && r.is_finite(),
            "expected r_m > l_m (the subsatellite stays on the mother's side of the centre)",
        )?;
        Ok(())
    }
}

fn positive(field: &'static str, value: f64) -> Result<(), ParamError> {
    check(
        field,
        value,
        value > 0.0 && value.is_finite(),
        "expected a finite value > 0",
    )
}

fn check(field: &'static str, value: f64, ok: bool, expected: &'static str) -> Result<(), ParamError> {
    if ok {
        Ok(())
    } else {
        Err(ParamError::Invalid { field, value, expected })
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn partial_toml_overrides_the_preset() {
        let p =
            ModelParams::from_toml_str("model = \"rig\"\nphi_deg = 12.19\ndamping_ratio = 0\n", "t").expect("valid");
        let ModelParams::Rig(rig) = p else {
            panic!("expected rig")
        };
        assert_eq!(rig.phi_deg, 12.19);
        assert_eq!(rig.drag_per_s(), 0.0);
        assert_eq!(rig.l_m, 0.40);
    }

    #[test]
    fn paper_rig_drag_is_0_0889() {
        let c = RigParams::default().drag_per_s();
        assert!((c - 0.088924).abs() < 1e-6, "c = {c}");
    }

    #[test]
    fn unknown_key_is_rejected_with_its_name() {
        let err = ModelParams::from_toml_str("model = \"rig\"\nphi = 12\n", "rig.toml").unwrap_err();
        let msg = err.to_string();
        assert!(msg.contains("rig.toml") && msg.contains("phi"), "{msg}");
    }

    #[test]
    fn out_of_range_value_names_the_field() {
        let err = ModelParams::from_toml_str("model = \"orbit\"\ne_m = 60000.0\n", "o.toml").unwrap_err();
        assert!(err.to_string().contains("e_m"), "{err}");
    }
}
