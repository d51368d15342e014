//! Why a real-time thread ran late (the host's serial link, the simulator's
//! MCU): each pass of its loop is cut into named sections, timed, and the
//! thread's own scheduler and memory counters (`getrusage(RUSAGE_THREAD)`)
//! are read around it, with the time the hypervisor took from the CPU it ran
//! on (the `steal` column of `/proc/stat`). A late pass is then explained by
//! where its time went: stolen time is a virtual machine's vCPU frozen by its
//! host (no program inside can help it, and a lab PC that is not a VM has
//! none); a sleep with no voluntary switch beyond the sleep itself means the
//! thread was runnable but not run; a section that blocked (voluntary
//! switches, page faults) means it waited on the kernel or on a lock shared
//! with other threads.

use std::fmt;
use std::time::Duration;

use crate::clock::Stopwatch;

use nix::sys::resource::{getrusage, UsageWho};

/// Times one pass of a loop, section by section.
#[derive(Debug)]
pub struct PassTimer {
    sections: &'static [&'static str],
    start: Stopwatch,
    /// Each section's end since the start (no allocation per pass).
    marks: [Duration; MAX_SECTIONS],
    at: usize,
    usage: Usage,
    steal: Option<Steal>,
}

/// The most sections a pass may have.
pub const MAX_SECTIONS: usize = 8;

/// Where a pass's time went (see [`PassTimer::explain`]).
#[derive(Debug, Clone, PartialEq)]
pub struct Lateness {
    /// The sections that took 1 ms or more, with their durations [ms].
    pub slow: Vec<(&'static str, f64)>,
    /// Voluntary context switches (the thread blocked or slept).
    pub voluntary: i64,
    /// Involuntary context switches (preempted while runnable).
    pub involuntary: i64,
    /// Minor page faults (memory first touched, or remapped).
    pub minor_faults: i64,
    /// Major page faults (waited for I/O).
    pub major_faults: i64,
    /// Time the hypervisor took from the CPU the pass started on [ms]
    /// (10 ms resolution; `None` where the OS does not tell).
    pub stolen_ms: Option<f64>,
}

impl PassTimer {
    /// Starts timing a pass of `sections` (at most [`MAX_SECTIONS`]; more are not timed) now.
    pub fn start(sections: &'static [&'static str]) -> Self {
        Self {
            sections,
            start: Stopwatch::start(),
            marks: [Duration::ZERO; MAX_SECTIONS],
            at: 0,
            usage: Usage::now(),
            steal: Steal::now(),
        }
    }

    /// Ends the current section (the next of the pass's sections).
    pub fn mark(&mut self) {
        if self.at < self.sections.len().min(MAX_SECTIONS) {
            self.marks[self.at] = self.start.elapsed();
            self.at += 1;
        }
    }

    /// The pass's whole duration.
    pub fn elapsed(&self) -> Duration {
        self.start.elapsed()
    }

    /// Where the pass's time went so far.
    pub fn explain(&self) -> Lateness {
        let d = Usage::now().minus(self.usage);
        let mut prev = Duration::ZERO;
        let mut slow = Vec::new();
        for (&name, &m) in self.sections.iter().zip(&self.marks[..self.at]) {
            let took = m.saturating_sub(prev);
            if took >= Duration::from_millis(1) {
                slow.push((name, took.as_secs_f64() * 1e3));
            }
            prev = m;
        }
        Lateness {
            slow,
            voluntary: d.voluntary,
            involuntary: d.involuntary,
            minor_faults: d.minor_faults,
            major_faults: d.major_faults,
            stolen_ms: self.steal.and_then(|s| s.since_ms()),
        }
    }
}

impl fmt::Display for Lateness {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        if self.slow.is_empty() {
            write!(f, "no section over 1 ms")?;
        }
        for (k, (name, ms)) in self.slow.iter().enumerate() {
            write!(f, "{}{name} {ms:.1} ms", if k > 0 { ", " } else { "" })?;
        }
        write!(
            f,
            "; meanwhile {} voluntary and {} involuntary switches, {} minor and {} major page faults",
            self.voluntary, self.involuntary, self.minor_faults, self.major_faults
        )?;
        match self.stolen_ms {
            Some(ms) => write!(f, ", {ms:.0} ms stolen by the hypervisor"),
            None => write!(f, ", stolen time unknown"),
        }
    }
}

/// The thread's counters at one instant.
#[derive(Debug, Clone, Copy, Default, PartialEq, Eq)]
struct Usage {
    voluntary: i64,
    involuntary: i64,
    minor_faults: i64,
    major_faults: i64,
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

/// The steal counter of the CPU the calling thread runs on.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
struct Steal {
    cpu: usize,
    /// `/proc/stat`'s steal column [USER_HZ ticks].
    ticks: u64,
}

/// How old a thread's last steal reading may be before a pass reads anew:
/// `/proc/stat` takes some 20 µs to read, too much for every pass of a loop
/// that runs a thousand times a second, and it counts in 10 ms ticks anyway.
const STEAL_REFRESH: Duration = Duration::from_millis(10);

thread_local! {
    static LAST_STEAL: std::cell::Cell<Option<(Stopwatch, Steal)>> = const { std::cell::Cell::new(None) };
}

impl Steal {
    /// The calling thread's CPU and its steal counter, read at most
    /// [`STEAL_REFRESH`] ago (anew if the thread moved to another CPU).
    fn now() -> Option<Self> {
        let cpu = nix::sched::sched_getcpu().ok()?;
        LAST_STEAL.with(|last| {
            if let Some((_, s)) = last
                .get()
                .filter(|(at, s)| s.cpu == cpu && at.elapsed() < STEAL_REFRESH)
            {
                return Some(s);
            }
            let s = Self {
                cpu,
                ticks: steal_ticks(cpu)?,
            };
            last.set(Some((Stopwatch::start(), s)));
            Some(s)
        })
    }

    /// Steal on the same CPU since this reading [ms].
    fn since_ms(self) -> Option<f64> {
        let now = steal_ticks(self.cpu)?;
        let hz = nix::unistd::sysconf(nix::unistd::SysconfVar::CLK_TCK).ok()??;
        Some(now.saturating_sub(self.ticks) as f64 * 1e3 / hz as f64)
    }
}

/// `/proc/stat`'s steal column for `cpu` (its 8th number).
fn steal_ticks(cpu: usize) -> Option<u64> {
    let stat = std::fs::read_to_string("/proc/stat").ok()?;
    parse_steal(&stat, cpu)
}

fn parse_steal(stat: &str, cpu: usize) -> Option<u64> {
    let name = format!("cpu{cpu}");
    let line = stat
        .lines()
        .find(|l| l.split_whitespace().next() == Some(name.as_str()))?;
    line.split_whitespace().nth(8)?.parse().ok()
}

#[cfg(test)]
mod tests {
    use super::*;

    const SECTIONS: [&str; 2] = ["clock", "pty read"];

    #[test]
    fn a_slow_section_is_named_with_its_duration() {
        let mut p = PassTimer::start(&SECTIONS);
        p.mark(); // clock
        std::thread::sleep(Duration::from_millis(5));
        p.mark(); // pty read
        let e = p.explain();
        assert_eq!(e.slow.len(), 1, "{e}");
        assert_eq!(e.slow[0].0, "pty read");
        assert!(e.slow[0].1 >= 5.0, "{e}");
        // The sleep blocked the thread: at least one voluntary switch.
        assert!(e.voluntary >= 1, "{e}");
        assert!(e.to_string().starts_with("pty read "), "{e}");
    }

    #[test]
    fn the_steal_column_is_read_for_the_named_cpu_only() {
        let stat = "cpu  2781577 14 232351 1425862 4686 0 9586 3418 0 0\n\
                    cpu0 1331802 2 108523 780548 1235 0 5144 1668 0 0\n\
                    cpu1 1449775 11 123828 645314 3451 0 4442 1750 0 0\n\
                    cpu10 1 1 1 1 1 1 1 99 0 0\n";
        assert_eq!(parse_steal(stat, 0), Some(1668));
        assert_eq!(parse_steal(stat, 1), Some(1750));
        assert_eq!(parse_steal(stat, 10), Some(99));
        assert_eq!(parse_steal(stat, 2), None);
        // On this machine: the CPU we run on has a steal counter.
        assert!(Steal::now().is_some_and(|s| s.since_ms().is_some()));
    }
}
