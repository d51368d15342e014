//! A sweep over rig designs (`campaign --design FILE`): a TOML of grids
//! over the nominal rig's parameters, e.g.
//!
//! ```toml
//! l_m = [0.3, 0.4, 0.5]
//! m1_kg = [0.05, 0.1]
//! ```
//!
//! Every combination is one design (here six), whose nominal rig is the
//! base with those values; the campaign runs each case on each design, and
//! a row's case is `design/case` (`l_m=0.3,m1_kg=0.05/descent-0.6`). The
//! draws of one index perturb every design alike (the spread is relative:
//! common random numbers), so designs are compared on the same luck.

use std::path::Path;

use serde::Serialize;

use crate::dynamics::RigParams;

/// One design: its label and its nominal rig.
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct Design {
    /// `key=value` pairs, comma-separated, in the file's key order (sorted).
    pub label: String,
    /// The nominal rig of this design.
    pub nominal: RigParams,
}

/// A design file that cannot be used.
#[derive(Debug, thiserror::Error)]
pub enum DesignError {
    /// The file could not be read.
    #[error("cannot read design file {path}: {source}")]
    Io {
        /// The file.
        path: String,
        /// Why.
        source: std::io::Error,
    },
    /// Not TOML.
    #[error("design file {path}: {message}")]
    Toml {
        /// The file.
        path: String,
        /// The parser's message (with line and column).
        message: String,
    },
    /// A key whose value is not a non-empty array of numbers.
    #[error("design file {path}: `{key}`: expected a non-empty array of numbers, e.g. {key} = [0.3, 0.4, 0.5]")]
    NotAGrid {
        /// The file.
        path: String,
        /// The key.
        key: String,
    },
    /// A key that is not a rig parameter.
    #[error("design file {path}: `{key}` is not a parameter of the rig model (expected one of {expected})")]
    Unknown {
        /// The file.
        path: String,
        /// The key.
        key: String,
        /// The rig's numeric parameters.
        expected: String,
    },
}

/// The designs of the file at `path`, over `base`.
pub fn load(path: &Path, base: &RigParams) -> Result<Vec<Design>, DesignError> {
    let shown = path.display().to_string();
    let text = std::fs::read_to_string(path).map_err(|source| DesignError::Io {
        path: shown.clone(),
        source,
    })?;
    let table: toml::Table = toml::from_str(&text).map_err(|e| DesignError::Toml {
        path: shown.clone(),
        message: e.to_string(),
    })?;
    let base_json = serde_json::to_value(base).unwrap_or_default();
    let mut axes: Vec<(String, Vec<f64>)> = Vec::new();
    for (key, value) in &table {
        if !base_json.get(key).is_some_and(serde_json::Value::is_number) {
            let expected: Vec<&str> = base_json
                .as_object()
                .map(|o| {
                    o.iter()
                        .filter(|(_, v)| v.is_number())
                        .map(|(k, _)| k.as_str())
                        .collect()
                })
                .unwrap_or_default();
            return Err(DesignError::Unknown {
                path: shown,
                key: key.clone(),
                expected: expected.join(", "),
            });
        }
        let values: Option<Vec<f64>> = value.as_array().filter(|a| !a.is_empty()).and_then(|a| {
            a.iter()
                .map(|v| v.as_float().or_else(|| v.as_integer().map(|i| i as f64)))
                .collect()
        });
        let values = values.ok_or_else(|| DesignError::NotAGrid {
            path: shown.clone(),
            key: key.clone(),
        })?;
        axes.push((key.clone(), values));
    }
    Ok(product(&axes)
        .into_iter()
        .map(|point| design(base, &base_json, &axes, &point))
        .collect())
}

/// Every combination of one value per axis, the last axis fastest.
fn product(axes: &[(String, Vec<f64>)]) -> Vec<Vec<f64>> {
    axes.iter().fold(vec![Vec::new()], |acc, (_, values)| {
        acc.iter()
            .flat_map(|p| {
                values.iter().map(move |v| {
                    let mut q = p.clone();
                    q.push(*v);
                    q
                })
            })
            .collect()
    })
}

fn design(base: &RigParams, base_json: &serde_json::Value, axes: &[(String, Vec<f64>)], point: &[f64]) -> Design {
    let mut json = base_json.clone();
    let mut label = Vec::new();
    for ((key, _), v) in axes.iter().zip(point) {
        json[key] = serde_json::json!(v);
        label.push(format!("{key}={v}"));
    }
    Design {
        label: label.join(","),
        nominal: serde_json::from_value(json).unwrap_or_else(|_| base.clone()),
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn file(text: &str) -> tempfile::NamedTempFile {
        let f = tempfile::NamedTempFile::new().expect("tmp");
        std::fs::write(f.path(), text).expect("write");
        f
    }

    #[test]
    fn a_grid_gives_every_combination_over_the_base() {
        let f = file("l_m = [0.3, 0.4, 0.5]\nm1_kg = [0.05, 0.1]\n");
        let base = RigParams::default();
        let d = load(f.path(), &base).expect("designs");
        assert_eq!(d.len(), 6);
        assert_eq!(d[0].label, "l_m=0.3,m1_kg=0.05");
        assert_eq!(d[5].label, "l_m=0.5,m1_kg=0.1");
        assert_eq!((d[3].nominal.l_m, d[3].nominal.m1_kg), (0.4, 0.1));
        assert_eq!(d[3].nominal.m2_kg, base.m2_kg, "the rest as the base");
    }

    #[test]
    fn a_bad_design_file_names_the_key() {
        let base = RigParams::default();
        let e = load(file("tether = [1.0]").path(), &base).expect_err("unknown");
        assert!(
            e.to_string().contains("`tether` is not a parameter") && e.to_string().contains("l_m"),
            "{e}"
        );
        let e = load(file("l_m = 0.3").path(), &base).expect_err("not a grid");
        assert!(e.to_string().contains("`l_m`: expected a non-empty array"), "{e}");
        let e = load(file("l_m = []").path(), &base).expect_err("empty");
        assert!(e.to_string().contains("`l_m`"), "{e}");
        let e = load(file("l_m = [0.3,").path(), &base).expect_err("toml");
        assert!(e.to_string().contains("design file"), "{e}");
    }
}
