//! One stepper axis executing queued segments step-exactly.

use std::collections::VecDeque;

use firmware_protocol::message::{AxisCaps, Direction, ShutdownReason};

/// A queued segment (see `QueueStep` in the spec).
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct Segment {
    /// +1 or -1 step per step.
    pub dir: i32,
    /// Ticks before the first step.
    pub interval: u32,
    /// Steps.
    pub count: u16,
    /// Interval change per step [ticks].
    pub add: i32,
    /// More segments follow.
    pub more: bool,
}

#[derive(Debug, Clone, Copy)]
struct Active {
    seg: Segment,
    remaining: u16,
    next_interval: i64,
}

/// State of one axis.
#[derive(Debug, Clone)]
pub struct Axis {
    caps: AxisCaps,
    min_interval: u64,
    position: i32,
    last_step_clock: u64,
    queue: VecDeque<Segment>,
    active: Option<Active>,
    /// Every executed step `(clock, position after it)`, when logging.
    pub log: Option<Vec<(u64, i32)>>,
    /// Steps skipped on purpose (fault injection: stalled steps), counted.
    pub stalled: u64,
}

impl Axis {
    /// An idle axis at position 0.
    pub fn new(caps: AxisCaps, clock_hz: u32) -> Self {
        let min_interval = u64::from(clock_hz) / u64::from(caps.max_step_rate_hz.max(1));
        Self {
            caps,
            min_interval,
            position: 0,
            last_step_clock: 0,
            queue: VecDeque::new(),
            active: None,
            log: None,
            stalled: 0,
        }
    }

    /// Executed position [steps].
    pub fn position(&self) -> i32 {
        self.position
    }

    /// Segments waiting, the active one included.
    pub fn queue_depth(&self) -> u16 {
        (self.queue.len() + usize::from(self.active.is_some())) as u16
    }

    /// Sets the time of the last step (the base of the next segment).
    pub fn reset_step_clock(&mut self, clock: u64) {
        self.last_step_clock = clock;
    }

    /// Checks and queues a segment received at `now`.
    pub fn queue(
        &mut self,
        dir: Direction,
        interval: u32,
        count: u16,
        add: i32,
        more: bool,
        now: u64,
    ) -> Result<(), ShutdownReason> {
        if !self.caps.present || count == 0 {
            return Err(ShutdownReason::LimitViolation);
        }
        if usize::from(self.queue_depth()) >= usize::from(self.caps.queue_capacity) {
            return Err(ShutdownReason::QueueOverflow);
        }
        let dir = if dir == Direction::Forward { 1 } else { -1 };
        // Final position: queued segments included.
        let pending: i64 = self
            .queue
            .iter()
            .map(|s| i64::from(s.dir) * i64::from(s.count))
            .sum::<i64>()
            + self.active.map_or(0, |a| i64::from(a.seg.dir) * i64::from(a.remaining));
        let end = i64::from(self.position) + pending + i64::from(dir) * i64::from(count);
        if end < i64::from(self.caps.min_position) || end > i64::from(self.caps.max_position) {
            return Err(ShutdownReason::LimitViolation);
        }
        let first = i64::from(interval);
        let last = first + i64::from(add) * (i64::from(count) - 1);
        if first.min(last) < self.min_interval as i64 {
            return Err(ShutdownReason::LimitViolation);
        }
        if self.active.is_none() && self.queue.is_empty() && self.last_step_clock + u64::from(interval) < now {
            return Err(ShutdownReason::SegmentInPast);
        }
        self.queue.push_back(Segment {
            dir,
            interval,
            count,
            add,
            more,
        });
        Ok(())
    }

    /// Executes every step due at or before `now`.
    pub fn advance(&mut self, now: u64, stall: &mut dyn FnMut() -> bool) -> Result<(), ShutdownReason> {
        loop {
            if self.active.is_none() {
                let Some(seg) = self.queue.pop_front() else {
                    return Ok(());
                };
                self.active = Some(Active {
                    seg,
                    remaining: seg.count,
                    next_interval: i64::from(seg.interval),
                });
            }
            let Some(mut a) = self.active else { return Ok(()) };
            let at = self.last_step_clock + a.next_interval as u64;
            if at > now {
                return Ok(());
            }
            if stall() {
                self.stalled += 1;
            } else {
                self.position += a.seg.dir;
            }
            self.last_step_clock = at;
            if let Some(log) = &mut self.log {
                log.push((at, self.position));
            }
            a.remaining -= 1;
            a.next_interval += i64::from(a.seg.add);
            if a.remaining == 0 {
                self.active = None;
                if a.seg.more && self.queue.is_empty() {
                    return Err(ShutdownReason::QueueUnderrun);
                }
            } else {
                self.active = Some(a);
            }
        }
    }

    /// Drops all queued motion (shutdown).
    pub fn stop(&mut self) {
        self.queue.clear();
        self.active = None;
    }

    /// The axis has motion queued or running.
    pub fn is_busy(&self) -> bool {
        self.active.is_some() || !self.queue.is_empty()
    }
}
