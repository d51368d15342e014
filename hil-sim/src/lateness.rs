//! Why the simulator's MCU thread ran late: each pass of its loop is cut into
//! named sections, timed, and the thread's own scheduler and memory counters
//! (`getrusage(RUSAGE_THREAD)`) are read around it. A late pass is then
//! explained by where its time went: in `sleep` with no voluntary switch
//! beyond the sleep itself means the thread was runnable but not run (a CPU
//! taken by something of higher priority, or by the hypervisor); a section
//! that blocked (voluntary switches, page faults) means it waited on the
//! kernel or a lock shared with other threads.

use std::time::Duration;

use tetherlab::clock::Stopwatch;

use nix::sys::resource::{getrusage, UsageWho};

/// The sections of one pass of the simulator loop, in order.
pub const SECTIONS: [&str; 7] = [
    "clock",
    "pty read",
    "firmware",
    "pty write",
    "physics",
    "record",
    "sleep",
];

/// Times one pass of the loop, section by section.
#[derive(Debug)]
pub struct PassTimer {
    start: Stopwatch,
    marks: [Duration; SECTIONS.len()],
    at: usize,
    usage: Usage,
}

/// The thread's counters at one instant.
#[derive(Debug, Clone, Copy, Default, PartialEq, Eq)]
struct Usage {
    /// Voluntary context switches (the thread blocked or slept).
    voluntary: i64,
    /// Involuntary context switches (preempted while runnable).
    involuntary: i64,
    /// Minor page faults (memory first touched, or remapped).
    minor_faults: i64,
    /// Major page faults (waited for I/O).
    major_faults: i64,
}

impl PassTimer {
    /// Starts timing a pass now.
    pub fn start() -> Self {
        Self {
            start: Stopwatch::start(),
            marks: [Duration::ZERO; SECTIONS.len()],
            at: 0,
            usage: Usage::now(),
        }
    }

    /// Ends the current section (the next of [`SECTIONS`]).
    pub fn mark(&mut self) {
        if let Some(m) = self.marks.get_mut(self.at) {
            *m = self.start.elapsed();
        }
        self.at += 1;
    }

    /// The pass's whole duration.
    pub fn elapsed(&self) -> Duration {
        self.start.elapsed()
    }

    /// Where the pass's time went, for the simulator's log: the sections
    /// that took 1 ms or more, and what the thread's counters did meanwhile.
    pub fn explain(&self) -> String {
        let d = Usage::now().minus(self.usage);
        let mut prev = Duration::ZERO;
        let mut slow = Vec::new();
        for (name, &m) in SECTIONS.iter().zip(&self.marks).take(self.at) {
            let took = m.saturating_sub(prev);
            if took >= Duration::from_millis(1) {
                slow.push(format!("{name} {:.1} ms", took.as_secs_f64() * 1e3));
            }
            prev = m;
        }
        let slow = if slow.is_empty() {
            "no section over 1 ms".into()
        } else {
            slow.join(", ")
        };
        format!(
            "{slow}; meanwhile {} voluntary and {} involuntary switches, {} minor and {} major page faults",
            d.voluntary, d.involuntary, d.minor_faults, d.major_faults
        )
    }
}

impl Usage {
    fn now() -> Self {
        getrusage(UsageWho::RUSAGE_THREAD)
            .map(|u| Self {
                voluntary: u.voluntary_context_switches(),
                involuntary: u.involuntary_context_switches(),
                minor_faults: u.minor_page_faults(),
                major_faults: u.major_page_faults(),
            })
            .unwrap_or_default()
    }

    fn minus(self, o: Self) -> Self {
        Self {
            voluntary: self.voluntary - o.voluntary,
            involuntary: self.involuntary - o.involuntary,
            minor_faults: self.minor_faults - o.minor_faults,
            major_faults: self.major_faults - o.major_faults,
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn a_slow_section_is_named_with_its_duration() {
        let mut p = PassTimer::start();
        p.mark(); // clock
        std::thread::sleep(Duration::from_millis(5));
        p.mark(); // pty read
        let e = p.explain();
        assert!(e.starts_with("pty read "), "{e}");
        assert!(!e.contains("clock"), "{e}");
        // The sleep blocked the thread: at least one voluntary switch.
        assert!(!e.contains(" 0 voluntary"), "{e}");
    }
}
