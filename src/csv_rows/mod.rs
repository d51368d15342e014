//! Every CSV file tetherlab writes, through the `csv` crate with serde rows:
//! a file's columns are its row type's fields (units in the names), in one
//! place per file, so a reader (a Python script, a spreadsheet, `replay`)
//! and every writer agree on one layout.
//!
//! - [`run`]: the run directory (`telemetry.csv`, `tracking.csv`,
//!   `truth.csv`, `frame_times.csv`, `commanded.csv`);
//! - [`motion`]: profiles, planned profiles and simulated trajectories;
//! - [`table`]: Table 1 of the paper, simulated and on the rig.
//!
//! A file written as it fills has its header written, and flushed, when it is
//! created, so a run that crashes still leaves a readable file.

use std::fs::File;
use std::io::{BufWriter, Write};
use std::path::Path;

use serde::Serialize;

pub mod motion;
pub mod run;
pub mod table;

/// A CSV file of `R` rows at `path`, its header already written and flushed.
pub fn create<R: Serialize + Default>(path: &Path) -> anyhow::Result<csv::Writer<BufWriter<File>>> {
    use anyhow::Context;
    let file = File::create(path).with_context(|| format!("cannot create {}", path.display()))?;
    writer::<R, _>(BufWriter::new(file)).with_context(|| format!("cannot write {}", path.display()))
}

/// A CSV writer of `R` rows into `out`, its header already written and flushed.
pub fn writer<R: Serialize + Default, W: Write>(mut out: W) -> std::io::Result<csv::Writer<W>> {
    writeln!(out, "{}", header::<R>())?;
    out.flush()?;
    Ok(csv::WriterBuilder::new().has_headers(false).from_writer(out))
}

/// Writes `rows` into `out`, header first (also when there are none), and flushes.
pub fn write_all<R: Serialize + Default, W: Write>(out: W, rows: impl IntoIterator<Item = R>) -> std::io::Result<()> {
    let mut w = writer::<R, W>(out)?;
    for r in rows {
        w.serialize(r)?;
    }
    w.flush()
}

/// The CSV text of `rows`, header first.
pub fn text<R: Serialize + Default>(rows: impl IntoIterator<Item = R>) -> std::io::Result<String> {
    let mut buf = Vec::new();
    write_all(&mut buf, rows)?;
    String::from_utf8(buf).map_err(std::io::Error::other)
}

/// `R`'s header line (no newline), as the csv crate names its fields.
pub fn header<R: Serialize + Default>() -> String {
    let mut w = csv::Writer::from_writer(Vec::new());
    // A flat row of numbers and options always serialises; an empty header
    // would fail every reader's first check loudly.
    let _ = w.serialize(R::default());
    let bytes = w.into_inner().unwrap_or_default();
    String::from_utf8_lossy(&bytes)
        .lines()
        .next()
        .unwrap_or_default()
        .to_owned()
}

/// An optional number's cell: empty when unknown or not finite (a fixed
/// camera's marker without a table angle is found, not placed).
pub(crate) fn finite(v: Option<f64>) -> Option<f64> {
    v.filter(|v| v.is_finite())
}

#[cfg(test)]
mod tests;
