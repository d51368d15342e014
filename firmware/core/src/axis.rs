//! One stepper axis: its segment queue and the step-time generator
//! (`t(i) = t(i-1) + interval + (i-1) add`, Klipper's `queue_step`).

use firmware_protocol::message::{AxisCaps, Direction, ShutdownReason};

use crate::config::MAX_QUEUE;

/// A queued segment (see `QueueStep` in the spec).
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
struct Segment {
    forward: bool,
    interval: u32,
    count: u16,
    add: i32,
    more: bool,
}

#[derive(Debug, Clone, Copy)]
struct Active {
    seg: Segment,
    remaining: u16,
    next_interval: i64,
}

/// A homing in progress (section 6.1 of the spec).
#[derive(Debug, Clone, Copy)]
struct Homing {
    /// Stepping forward now.
    forward: bool,
    interval: u32,
    /// Steps still allowed.
    left: u32,
    /// Steps made.
    made: u32,
    /// The switch was found: now stepping off it.
    releasing: bool,
}

/// What a due homing event did.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub(crate) enum HomeEvent {
    /// One step in this direction.
    Step(bool),
    /// The homing ended: switch found and left (position now 0), and the steps made.
    Done(bool, u32),
}

/// What executing the next due step did.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub(crate) struct Stepped {
    /// Direction of the step.
    pub forward: bool,
    /// The axis ran out of segments after one sent with `more = true`.
    pub underrun: bool,
}

/// State of one axis.
#[derive(Debug, Clone)]
pub(crate) struct Axis {
    caps: AxisCaps,
    /// Shortest allowed interval: `ceil(clock_hz / max_step_rate_hz)` [ticks].
    min_interval: u64,
    position: i32,
    /// Position after every queued and running segment [steps].
    end_position: i64,
    last_step_clock: u64,
    queue: heapless::Deque<Segment, MAX_QUEUE>,
    active: Option<Active>,
    homing: Option<Homing>,
}

impl Axis {
    pub fn new(caps: AxisCaps, clock_hz: u32) -> Self {
        let rate = u64::from(caps.max_step_rate_hz.max(1));
        Self {
            caps,
            min_interval: u64::from(clock_hz).div_ceil(rate),
            position: 0,
            end_position: 0,
            last_step_clock: 0,
            queue: heapless::Deque::new(),
            active: None,
            homing: None,
        }
    }

    pub fn position(&self) -> i32 {
        self.position
    }

    /// Segments waiting, the executing one included.
    pub fn queue_depth(&self) -> u16 {
        (self.queue.len() + usize::from(self.active.is_some())) as u16
    }

    pub fn is_busy(&self) -> bool {
        self.active.is_some() || !self.queue.is_empty() || self.homing.is_some()
    }

    pub fn is_homing(&self) -> bool {
        self.homing.is_some()
    }

    /// Starts homing an idle axis at `now` (the caller checks it is idle).
    pub fn start_homing(
        &mut self,
        dir: Direction,
        interval: u32,
        max_steps: u32,
        now: u64,
    ) -> Result<(), ShutdownReason> {
        if !self.caps.present {
            return Err(ShutdownReason::AxisAbsent);
        }
        if u64::from(interval) < self.min_interval {
            return Err(ShutdownReason::StepRate);
        }
        self.last_step_clock = now;
        self.homing = Some(Homing {
            forward: dir == Direction::Forward,
            interval,
            left: max_steps,
            made: 0,
            releasing: false,
        });
        Ok(())
    }

    /// The homing event due at [`Axis::next_due`], given the switch now.
    pub fn home_event(&mut self, switch_closed: bool, at: u64) -> Option<HomeEvent> {
        let mut h = self.homing.take()?;
        if !h.releasing && switch_closed {
            h.releasing = true;
            h.forward = !h.forward;
        }
        if h.releasing && !switch_closed {
            self.position = 0;
            self.end_position = 0;
            self.last_step_clock = at;
            return Some(HomeEvent::Done(true, h.made));
        }
        if h.left == 0 {
            self.last_step_clock = at;
            return Some(HomeEvent::Done(false, h.made));
        }
        h.left -= 1;
        h.made += 1;
        self.position += if h.forward { 1 } else { -1 };
        self.end_position = i64::from(self.position);
        self.last_step_clock = at;
        let forward = h.forward;
        self.homing = Some(h);
        Some(HomeEvent::Step(forward))
    }

    /// Sets the time of the last step; the caller checks the axis is idle.
    pub fn reset_step_clock(&mut self, clock: u64) {
        self.last_step_clock = clock;
    }

    /// Checks a segment received at `now` and queues it (section 6 of the spec).
    pub fn queue(
        &mut self,
        dir: Direction,
        interval: u32,
        count: u16,
        add: i32,
        more: bool,
        now: u64,
    ) -> Result<(), ShutdownReason> {
        if !self.caps.present {
            return Err(ShutdownReason::AxisAbsent);
        }
        if count == 0 {
            return Err(ShutdownReason::EmptySegment);
        }
        let capacity = usize::from(self.caps.queue_capacity).min(MAX_QUEUE);
        if usize::from(self.queue_depth()) >= capacity {
            return Err(ShutdownReason::QueueOverflow);
        }
        let forward = dir == Direction::Forward;
        let end = self.end_position + if forward { 1 } else { -1 } * i64::from(count);
        if end < i64::from(self.caps.min_position) || end > i64::from(self.caps.max_position) {
            return Err(ShutdownReason::PositionLimit);
        }
        let first = i64::from(interval);
        let last = first + i64::from(add) * (i64::from(count) - 1);
        if first.min(last) < self.min_interval as i64 {
            return Err(ShutdownReason::StepRate);
        }
        if !self.is_busy() && self.last_step_clock + u64::from(interval) < now {
            return Err(ShutdownReason::SegmentInPast);
        }
        let seg = Segment {
            forward,
            interval,
            count,
            add,
            more,
        };
        self.queue.push_back(seg).map_err(|_| ShutdownReason::QueueOverflow)?;
        self.end_position = end;
        Ok(())
    }

    /// Clock of the next step, if any is queued.
    pub fn next_due(&self) -> Option<u64> {
        if let Some(h) = &self.homing {
            return Some(self.last_step_clock + u64::from(h.interval));
        }
        match (&self.active, self.queue.front()) {
            (Some(a), _) => Some(self.last_step_clock + a.next_interval as u64),
            (None, Some(s)) => Some(self.last_step_clock + u64::from(s.interval)),
            (None, None) => None,
        }
    }

    /// Executes the next step (due at [`Axis::next_due`]).
    pub fn step(&mut self) -> Option<Stepped> {
        let at = self.next_due()?;
        let mut a = match self.active.take() {
            Some(a) => a,
            None => {
                let seg = self.queue.pop_front()?;
                Active {
                    seg,
                    remaining: seg.count,
                    next_interval: i64::from(seg.interval),
                }
            }
        };
        self.position += if a.seg.forward { 1 } else { -1 };
        self.last_step_clock = at;
        a.remaining -= 1;
        a.next_interval += i64::from(a.seg.add);
        let mut underrun = false;
        if a.remaining > 0 {
            self.active = Some(a);
        } else {
            underrun = a.seg.more && self.queue.is_empty();
        }
        Some(Stepped {
            forward: a.seg.forward,
            underrun,
        })
    }

    /// Drops every step due after `clock`: the running segment and the
    /// queue are cut there. Returns the clock of the last step kept (the
    /// next segment counts from it) and the position after it.
    pub fn truncate_after(&mut self, clock: u64) -> (u64, i32) {
        let mut t = self.last_step_clock;
        let mut pos = i64::from(self.position);
        // How many of `count` steps from `t` (first after `interval`, then `add` more each) are at or before `clock`.
        let keep = |forward: bool, interval: i64, count: u16, add: i32, t: &mut u64, pos: &mut i64| -> u16 {
            let (mut iv, mut kept) = (interval, 0u16);
            while kept < count && (*t as i64 + iv) as u64 <= clock {
                *t = (*t as i64 + iv) as u64;
                iv += i64::from(add);
                kept += 1;
                *pos += if forward { 1 } else { -1 };
            }
            kept
        };
        let mut cut = false;
        if let Some(a) = &mut self.active {
            let kept = keep(a.seg.forward, a.next_interval, a.remaining, a.seg.add, &mut t, &mut pos);
            if kept < a.remaining {
                cut = true;
                if kept == 0 {
                    self.active = None;
                } else {
                    a.remaining = kept;
                }
            }
        }
        let mut queue = heapless::Deque::new();
        while let Some(mut seg) = self.queue.pop_front() {
            if cut {
                continue;
            }
            let kept = keep(
                seg.forward,
                i64::from(seg.interval),
                seg.count,
                seg.add,
                &mut t,
                &mut pos,
            );
            if kept < seg.count {
                cut = true;
                seg.count = kept;
            }
            if seg.count > 0 {
                let _ = queue.push_back(seg);
            }
        }
        self.queue = queue;
        self.end_position = pos;
        (t, pos as i32)
    }

    /// Drops all queued and running motion after the last executed step (Halt, shutdown).
    pub fn stop(&mut self) {
        self.queue.clear();
        self.active = None;
        self.homing = None;
        self.end_position = i64::from(self.position);
    }
}
