//! Real-time priority for the threads that must never starve: the host's
//! serial link (heartbeats, acks, retransmissions, streaming) and, in the
//! simulated rig, the thread that plays the MCU (a real MCU is never
//! descheduled by the PC's load).
//!
//! `SCHED_FIFO` puts such a thread ahead of every normal thread on the
//! machine, however busy: it wakes within microseconds of its timer or its
//! bytes. Those threads sleep most of the time, and Linux keeps 5 % of each
//! second for normal threads (`kernel.sched_rt_runtime_us`), so a bug cannot
//! lock up the PC. Raising needs root or `CAP_SYS_NICE` (or an `rtprio` limit
//! in `/etc/security/limits.conf`); without it the thread keeps its normal
//! priority and the caller logs that it did.

pub mod lateness;

use thread_priority::{
    set_thread_priority_and_policy, thread_native_id, RealtimeThreadSchedulePolicy, ThreadPriority,
    ThreadPriorityValue, ThreadSchedulePolicy,
};

/// The `SCHED_FIFO` priority used (1..=99; the kernel's own threads use 50 and up).
pub const FIFO_PRIORITY: u8 = 40;

/// How a thread's priority ended up.
#[derive(Debug, Clone, PartialEq, Eq)]
pub enum Priority {
    /// `SCHED_FIFO` at [`FIFO_PRIORITY`].
    Realtime,
    /// Normal priority: raising it was not allowed (the OS's reason).
    Normal(String),
}

/// Raises the calling thread to `SCHED_FIFO` where the OS allows it.
pub fn raise_current_thread() -> Priority {
    let value = match ThreadPriorityValue::try_from(FIFO_PRIORITY) {
        Ok(v) => v,
        Err(e) => return Priority::Normal(e.to_string()),
    };
    match set_thread_priority_and_policy(
        thread_native_id(),
        ThreadPriority::Crossplatform(value),
        ThreadSchedulePolicy::Realtime(RealtimeThreadSchedulePolicy::Fifo),
    ) {
        Ok(()) => Priority::Realtime,
        Err(e) => Priority::Normal(format!("{e:?}")),
    }
}

/// Puts the calling thread back to normal priority (`SCHED_OTHER`).
pub fn lower_current_thread() {
    // Failing leaves it real-time: harmless for a thread that sleeps on its I/O.
    let _ = set_thread_priority_and_policy(
        thread_native_id(),
        ThreadPriority::Crossplatform(ThreadPriorityValue::try_from(0u8).expect("0 is a valid value")),
        ThreadSchedulePolicy::Normal(thread_priority::NormalThreadSchedulePolicy::Other),
    );
}

/// [`raise_current_thread`], logged: `what` names the thread.
pub fn raise_current_thread_logged(what: &str) -> Priority {
    let p = raise_current_thread();
    match &p {
        Priority::Realtime => tracing::info!(
            thread = what,
            priority = FIFO_PRIORITY,
            "real-time priority (SCHED_FIFO)"
        ),
        Priority::Normal(why) => tracing::warn!(
            thread = what,
            reason = %why,
            "real-time priority not allowed (needs root, CAP_SYS_NICE or an rtprio limit): normal priority, a busy PC may delay it"
        ),
    }
    p
}
