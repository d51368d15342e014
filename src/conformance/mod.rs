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
pub mod probe;
#[cfg(test)]
mod probe_tests;
pub mod pty;
mod stalls;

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
    /// How long the PC itself was frozen within `[from_s, to_s]` (host time) [s]:
    /// a check widens an interval it measured by this much, and no more.
    fn frozen_s(&self, _from_s: f64, _to_s: f64) -> f64 {
        0.0
    }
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

/// Checks that take long on a real-time target (the dead-link cycles: about
/// 45 s): the README's test command leaves them to CI's conformance steps,
/// which run every check on `tetherlab-sim` and on QEMU.
pub const LONG_CHECKS: &[&str] = &["dead-link-recovery"];

/// Names of every check but the [`LONG_CHECKS`], in the order they run.
pub fn quick_check_names() -> Vec<&'static str> {
    check_names().into_iter().filter(|c| !LONG_CHECKS.contains(c)).collect()
}

/// Names of every check, in the order they run.
pub fn check_names() -> Vec<&'static str> {
    checks::ALL.iter().map(|c| c.0).collect()
}

/// Runs the checks named in `only` (all when empty) against `t`, printing
/// one line per check to stdout, and returns the results.
///
/// Against a target in real time (a pty) the calling thread runs at real-time
/// priority, as the daemon's serial thread does: many checks time the MCU's
/// answers, and a busy PC must not delay the host's reading or its acks.
pub fn run(t: &mut dyn Transport, only: &[&str]) -> Vec<CheckResult> {
    let realtime = t.jitter_s() > 0.0;
    if realtime {
        crate::realtime::raise_current_thread_logged("conformance probe");
    }
    let results = run_checks(t, only);
    if realtime {
        crate::realtime::lower_current_thread();
    }
    results
}

fn run_checks(t: &mut dyn Transport, only: &[&str]) -> Vec<CheckResult> {
    let mut results = Vec::new();
    for &(name, check) in checks::ALL {
        if !only.is_empty() && !only.contains(&name) {
            continue;
        }
        let mut outcome = run_one(t, check);
        if let (Outcome::Fail(d), Some(frozen_s)) = (&outcome.outcome, outcome.frozen_s) {
            // The PC stopped while the MCU was being timed: the failure says
            // nothing about the MCU. Once more; a second failure stands.
            println!(
                "conformance RETRY {name:<20} the PC froze {:.1} ms during it: {d}",
                frozen_s * 1e3
            );
            outcome = run_one(t, check);
        }
        let outcome = outcome.outcome;
        let (tag, text) = match &outcome {
            Outcome::Pass(d) => ("PASS", d),
            Outcome::Fail(d) => ("FAIL", d),
        };
        println!("conformance {tag} {name:<20} {text}");
        results.push(CheckResult { name, outcome });
    }
    results
}

/// A freeze of the PC this long during a failed check makes it inconclusive [s].
const INCONCLUSIVE_FREEZE_S: f64 = 0.01;

struct Tried {
    outcome: Outcome,
    /// The PC froze this long during the check, if at least [`INCONCLUSIVE_FREEZE_S`] [s].
    frozen_s: Option<f64>,
}

fn run_one(t: &mut dyn Transport, check: checks::Check) -> Tried {
    let t0 = t.now_s();
    let mut probe = Probe::new(t);
    let outcome = match check(&mut probe) {
        Ok(checks::Done::Pass(d)) => Outcome::Pass(d),
        Err(e) => Outcome::Fail(e),
    };
    drop(probe);
    let frozen_s = t.frozen_s(t0, t.now_s());
    Tried {
        outcome,
        frozen_s: (frozen_s >= INCONCLUSIVE_FREEZE_S).then_some(frozen_s),
    }
}
