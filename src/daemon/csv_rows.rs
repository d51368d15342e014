//! The run directory's CSV files written through the `csv` crate with serde
//! rows: a file's columns are its row type's fields (units in the names), and
//! its header is written, and flushed, when the file is created, so a run
//! that crashes still leaves a readable file.

use std::fs::File;
use std::io::{BufWriter, Write};
use std::path::Path;

use anyhow::Context;
use serde::Serialize;

/// One `telemetry.csv` row: an MCU sample on the run's time axis.
#[derive(Debug, Default, Serialize)]
pub struct TelemetryRow {
    /// Arrival [s of host time].
    pub host_s: f64,
    /// MCU clock of the sample [ticks].
    pub mcu_clock: u64,
    /// Run time [s from the transit start].
    pub t_s: f64,
    /// Reel position [steps].
    pub reel_steps: i32,
    /// Main-shaft position [steps].
    pub shaft_steps: i32,
    /// Slider position [steps].
    pub slider_steps: i32,
    /// L1 of the reel's position [m].
    #[serde(rename = "L1_m")]
    pub l1_m: f64,
    /// Table angle of the shaft's position [rad].
    pub shaft_rad: f64,
    /// Reel segments queued.
    pub reel_queue: u16,
    /// Main-shaft segments queued.
    pub shaft_queue: u16,
    /// Fault flag bits.
    pub faults: u8,
    /// 1 while the clamp holds the subsatellite.
    pub clamp_hold: u8,
}

/// One `truth.csv` row of a dry-run: the simulator's true state at a frame.
#[derive(Debug, Default, Serialize)]
pub struct TruthRow {
    /// Run time of the frame [s].
    pub t_s: f64,
    /// True L1 [m].
    #[serde(rename = "L1_m")]
    pub l1_m: f64,
    /// True th1 [rad].
    pub theta1_rad: f64,
    /// True th2 [rad].
    pub theta2_rad: f64,
}

/// One `commanded.csv` row: the planned motion at a run time.
#[derive(Debug, Default, Serialize)]
pub struct CommandedRow {
    /// Run time [s], to 0.1 ms.
    pub t_s: f64,
    /// Commanded L1 [m].
    #[serde(rename = "L1_m")]
    pub l1_m: f64,
    /// Commanded L1dot [m/s] (0 outside the transit).
    #[serde(rename = "L1dot_mps")]
    pub l1dot_mps: f64,
    /// The reel's position for it [steps, fractional].
    pub reel_steps: f64,
    /// Table angle [rad].
    pub shaft_rad: f64,
    /// Table rate [rad/s].
    pub shaft_radps: f64,
}

/// A CSV file of `R` rows at `path`, its header already written and flushed.
pub fn create<R: Serialize + Default>(path: &Path) -> anyhow::Result<csv::Writer<BufWriter<File>>> {
    let file = File::create(path).with_context(|| format!("cannot create {}", path.display()))?;
    let mut out = BufWriter::new(file);
    out.write_all(header::<R>()?.as_bytes())?;
    out.flush()?;
    Ok(csv::WriterBuilder::new().has_headers(false).from_writer(out))
}

/// The CSV text of `rows`, header first.
pub fn text<R: Serialize>(rows: impl IntoIterator<Item = R>) -> anyhow::Result<String> {
    let mut w = csv::Writer::from_writer(Vec::new());
    for r in rows {
        w.serialize(r)?;
    }
    Ok(String::from_utf8(w.into_inner()?)?)
}

/// `R`'s header line, as the csv crate names its fields.
fn header<R: Serialize + Default>() -> anyhow::Result<String> {
    let one = text([R::default()])?;
    Ok(one.lines().next().map(|h| format!("{h}\n")).unwrap_or_default())
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn a_file_has_its_header_before_any_row_and_rows_under_it() {
        let dir = tempfile::tempdir().expect("tmp");
        let p = dir.path().join("t.csv");
        let mut w = create::<TruthRow>(&p).expect("create");
        assert_eq!(
            std::fs::read_to_string(&p).expect("read"),
            "t_s,L1_m,theta1_rad,theta2_rad\n"
        );
        let row = TruthRow {
            t_s: 0.5,
            l1_m: 0.25,
            theta1_rad: -0.001,
            theta2_rad: 2e-7,
        };
        w.serialize(row).expect("row");
        w.flush().expect("flush");
        let mut r = csv::Reader::from_path(&p).expect("read");
        let rows: Vec<Vec<f64>> = r
            .records()
            .map(|x| x.expect("row").iter().map(|c| c.parse().expect("number")).collect())
            .collect();
        assert_eq!(rows, vec![vec![0.5, 0.25, -0.001, 2e-7]]);
    }
}
