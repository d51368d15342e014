//! The protocol conformance suite: one set of checks written from
//! `firmware-protocol/README.md`, run against any MCU behind a
//! [`Transport`]: the firmware core in-process on a manual clock
//! (`hil_sim::inprocess`), `tetherlab-sim` over its pty, a board on its
//! serial port ([`pty::SerialTransport`]). [`run`] prints one line per check.
//!
//! The suite has its own small host ([`Probe`]) on the protocol crate's link
//! layer, because several checks need what a well-behaved host never does:
//! bad CRCs, gaps, duplicates, silence, withheld acknowledgements.

mod checks;
mod probe;
pub mod pty;

use std::time::Duration;

pub use probe::{Identity, Probe};

/// A byte pipe to an MCU, and the passing of time.
pub trait Transport {
    /// Sends bytes to the MCU.
    fn write(&mut self, bytes: &[u8]) -> std::io::Result<()>;
    /// Waits at most `wait` for bytes from the MCU and appends what came;
    /// returns early once something came. Time passes either way.
    fn read(&mut self, out: &mut Vec<u8>, wait: Duration) -> std::io::Result<()>;
    /// Host time since the transport opened [s].
    fn now_s(&self) -> f64;
    /// Presses (`true`) or releases the hardware e-stop input; `false` if this target cannot.
    fn set_estop(&mut self, _pressed: bool) -> bool {
        false
    }
    /// Timing tolerance of the target [s]: 0 on a manual clock, a few ms over a pty.
    fn jitter_s(&self) -> f64;
}

/// How one check ended.
#[derive(Debug, Clone, PartialEq, Eq)]
pub enum Outcome {
    /// It holds; what was measured.
    Pass(String),
    /// It does not; what was seen.
    Fail(String),
}

/// One check's result.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct CheckResult {
    /// Check name (stable, used to select checks).
    pub name: &'static str,
    /// Its outcome.
    pub outcome: Outcome,
}

/// Names of every check, in the order they run.
pub fn check_names() -> Vec<&'static str> {
    checks::ALL.iter().map(|c| c.0).collect()
}

/// Runs the checks named in `only` (all when empty) against `t`, printing
/// one line per check to stdout, and returns the results.
pub fn run(t: &mut dyn Transport, only: &[&str]) -> Vec<CheckResult> {
    let mut results = Vec::new();
    for &(name, check) in checks::ALL {
        if !only.is_empty() && !only.contains(&name) {
            continue;
        }
        let mut probe = Probe::new(t);
        let outcome = match check(&mut probe) {
            Ok(checks::Done::Pass(d)) => Outcome::Pass(d),
            Err(e) => Outcome::Fail(e),
        };
        let (tag, text) = match &outcome {
            Outcome::Pass(d) => ("PASS", d),
            Outcome::Fail(d) => ("FAIL", d),
        };
        println!("conformance {tag} {name:<20} {text}");
        results.push(CheckResult { name, outcome });
    }
    results
}
