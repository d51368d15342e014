//! `tetherlab conformance`: the protocol conformance suite against a device
//! (a board on its serial port, `tetherlab-sim` or QEMU on a pty).

use std::path::PathBuf;

use anyhow::Context;
use clap::Args;

use tetherlab::conformance::{self, pty, pty::SerialTransport, Outcome};

/// Arguments of `tetherlab conformance`.
#[derive(Debug, Args)]
pub struct ConformanceArgs {
    /// Serial device of the MCU (e.g. /dev/ttyACM0, or the pty tetherlab-sim prints).
    #[arg(long)]
    device: PathBuf,
    /// Baud rate (ignored by USB CDC-ACM and ptys).
    #[arg(long, default_value_t = 250_000)]
    baud: u32,
    /// Timing tolerance of the target [ms]: 30 for a board or tetherlab-sim;
    /// an emulator on a shared PC needs more (QEMU: 100).
    #[arg(long, default_value_t = pty::JITTER_S * 1e3)]
    jitter_ms: f64,
    /// Run only this check (repeatable); default: all of them.
    #[arg(long = "check", value_name = "NAME")]
    checks: Vec<String>,
}

/// Runs the suite; fails if any check fails. Motors move: run it with the
/// rig's motors free to turn (or disconnected) and the subsatellite clamped.
pub fn run(a: ConformanceArgs) -> anyhow::Result<()> {
    let names = conformance::check_names();
    for c in &a.checks {
        anyhow::ensure!(
            names.contains(&c.as_str()),
            "--check {c}: no such check; the checks are {}",
            names.join(", ")
        );
    }
    anyhow::ensure!(
        a.jitter_ms.is_finite() && (0.0..=1000.0).contains(&a.jitter_ms),
        "--jitter-ms {}: expected 0 to 1000 ms",
        a.jitter_ms
    );
    let mut t = SerialTransport::open(&a.device, a.baud)
        .with_context(|| format!("cannot open {}", a.device.display()))?
        .with_jitter_s(a.jitter_ms * 1e-3);
    let only: Vec<&str> = a.checks.iter().map(String::as_str).collect();
    let results = conformance::run(&mut t, &only);
    let failed: Vec<&str> = results
        .iter()
        .filter(|r| matches!(r.outcome, Outcome::Fail(_)))
        .map(|r| r.name)
        .collect();
    println!(
        "conformance: {} of {} checks passed on {}",
        results.len() - failed.len(),
        results.len(),
        a.device.display()
    );
    anyhow::ensure!(failed.is_empty(), "conformance checks failed: {}", failed.join(", "));
    Ok(())
}
