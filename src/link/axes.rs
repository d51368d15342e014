//! Per-axis streaming state and the motions the session plans: the main
//! shaft's spin-up / constant rate / spin-down and the limit checks that run
//! before anything moves.

use std::collections::VecDeque;

use firmware_protocol::message::{Axis, AxisCaps, Direction, HostMessage};

use super::scale::AxisScale;
use super::steps::{segments, step_times, StepPlan};
use super::LinkError;

/// Sample spacing used to place steps [s].
pub(crate) const STEP_DT_S: f64 = 2e-5;

/// The table's rotation: constant angular acceleration to `omega` over
/// `ramp_s`, constant rate until `hold_until_s`, constant deceleration to rest
/// over `ramp_s`. Times from the shaft's start [s]; angles [rad].
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct ShaftMotion {
    /// Table rate [rad/s].
    pub omega_radps: f64,
    /// Spin-up and spin-down time [s].
    pub ramp_s: f64,
    /// End of the constant rate [s].
    pub hold_until_s: f64,
}

impl ShaftMotion {
    /// Total duration [s].
    pub fn duration_s(&self) -> f64 {
        self.hold_until_s + self.ramp_s
    }

    /// Table angle at `t_s` [rad].
    pub fn angle_rad(&self, t_s: f64) -> f64 {
        let (w, r, h) = (self.omega_radps, self.ramp_s, self.hold_until_s);
        let t = t_s.clamp(0.0, self.duration_s());
        if t < r {
            0.5 * w * t * t / r
        } else if t <= h {
            w * (t - 0.5 * r)
        } else {
            let d = t - h;
            w * (h - 0.5 * r) + w * d - 0.5 * w * d * d / r
        }
    }

    /// Table rate at `t_s` [rad/s].
    pub fn rate_radps(&self, t_s: f64) -> f64 {
        let (w, r, h) = (self.omega_radps, self.ramp_s, self.hold_until_s);
        if t_s <= 0.0 || t_s >= self.duration_s() {
            0.0
        } else if t_s < r {
            w * t_s / r
        } else if t_s <= h {
            w
        } else {
            w * (1.0 - (t_s - h) / r)
        }
    }
}

/// A ramp from `rate_radps` to rest at the deceleration `omega / ramp_s`,
/// in steps, counting from the clock of the axis's last queued step.
pub(crate) fn spin_down_plan(
    rate_radps: f64,
    decel_radps2: f64,
    shaft: &AxisScale,
    from_clock: u64,
    hz: f64,
) -> StepPlan {
    let dur = (rate_radps / decel_radps2).max(0.0);
    let n = |t: f64| shaft.steps_of(rate_radps * t - 0.5 * decel_radps2 * t * t);
    segments(&step_times(n, dur, STEP_DT_S), from_clock, hz)
}

/// One axis's segments and the ones the MCU still holds.
#[derive(Debug)]
pub(crate) struct AxisStream {
    pub axis: Axis,
    pub plan_start: u64,
    pending: VecDeque<(HostMessage, u64, u64)>,
    in_mcu: VecDeque<u64>,
    capacity: usize,
    /// End clock of the last segment sent (the plan start before any).
    pub last_sent_end: u64,
    /// Smallest time between a segment's sending and its first step [ticks].
    pub min_lead_ticks: f64,
    /// Smallest motion queued ahead of the MCU clock while more was to come
    /// [ticks]: how long the host could have stalled at worst without an underrun.
    pub min_ahead_ticks: f64,
}

impl AxisStream {
    pub fn new(axis: Axis, plan: &StepPlan, capacity: u16) -> Self {
        let mut s = Self {
            axis,
            plan_start: plan.start_clock,
            pending: VecDeque::new(),
            in_mcu: VecDeque::new(),
            capacity: usize::from(capacity).saturating_sub(2).max(1),
            last_sent_end: plan.start_clock,
            min_lead_ticks: f64::INFINITY,
            min_ahead_ticks: f64::INFINITY,
        };
        s.append(plan);
        s
    }

    /// Queues `plan` behind what is pending (its start clock must be the end of the last segment).
    pub fn append(&mut self, plan: &StepPlan) {
        let mut begin = plan.start_clock;
        let n = plan.segments.len();
        for (i, (s, end)) in plan.segments.iter().zip(plan.segment_ends()).enumerate() {
            let dir = if s.dir > 0 {
                Direction::Forward
            } else {
                Direction::Backward
            };
            let msg = HostMessage::QueueStep {
                axis: self.axis,
                dir,
                interval: s.interval,
                count: s.count,
                add: s.add,
                more: i + 1 < n,
            };
            self.pending.push_back((msg, begin, end));
            begin = end;
        }
    }

    /// After the MCU replaced everything after a cut (`Replaced`): nothing
    /// pending is sent, the MCU holds only the segments up to its last kept
    /// step at `last_step_clock`, and `plan` (counting from that step) follows.
    pub fn replace_after(&mut self, last_step_clock: u64, plan: &StepPlan) {
        self.pending.clear();
        let before = self.in_mcu.len();
        self.in_mcu.retain(|&end| end <= last_step_clock);
        if self.in_mcu.len() < before {
            // The segment the cut went through: kept up to its last step.
            self.in_mcu.push_back(last_step_clock);
        }
        self.last_sent_end = last_step_clock;
        self.append(plan);
    }

    /// The least time a full MCU queue covers anywhere in what is pending
    /// [ticks]: the longest host stall the queue can bridge on this plan
    /// (infinite when the whole rest fits in the queue).
    pub fn queue_cover_ticks(&self) -> f64 {
        let c = self.capacity;
        if self.pending.len() <= c {
            return f64::INFINITY;
        }
        (0..=self.pending.len() - c)
            .map(|k| (self.pending[k + c - 1].2 - self.pending[k].1) as f64)
            .fold(f64::INFINITY, f64::min)
    }

    /// Drops what has not been sent; returns whether anything was dropped.
    pub fn cancel_pending(&mut self) -> bool {
        let any = !self.pending.is_empty();
        self.pending.clear();
        any
    }

    pub fn end_clock(&self) -> u64 {
        self.pending.back().map_or(self.last_sent_end, |p| p.2)
    }

    pub fn done(&self) -> bool {
        self.pending.is_empty()
    }

    /// Segments to send now: starting within the lookahead, never more than
    /// the queue holds. A segment counts as held until `margin` ticks after
    /// its estimated end (the host's view of the MCU clock may run ahead).
    pub fn due(&mut self, now: f64, lookahead: f64, margin: f64) -> Vec<HostMessage> {
        while self.in_mcu.front().is_some_and(|&end| (end as f64) < now - margin) {
            self.in_mcu.pop_front();
        }
        let mut out = Vec::new();
        while self.in_mcu.len() < self.capacity {
            match self.pending.front() {
                Some(&(msg, begin, end)) if (begin as f64) < now + lookahead => {
                    out.push(msg);
                    self.in_mcu.push_back(end);
                    self.last_sent_end = end;
                    self.min_lead_ticks = self.min_lead_ticks.min(begin as f64 - now);
                    self.pending.pop_front();
                }
                _ => break,
            }
        }
        if !self.pending.is_empty() && self.last_sent_end as f64 > now {
            self.min_ahead_ticks = self.min_ahead_ticks.min(self.last_sent_end as f64 - now);
        }
        out
    }
}

/// Refuses a plan outside the axis's range or step rate.
pub(crate) fn check_limits(name: &str, plan: &StepPlan, caps: &AxisCaps, hz: f64) -> Result<(), LinkError> {
    if plan.segments.is_empty() {
        return Ok(());
    }
    if !caps.present {
        return Err(LinkError::Limits(format!("the {name} axis is not fitted")));
    }
    let (lo, hi) = plan
        .ideal
        .iter()
        .fold((0i64, 0i64), |(a, b), &(_, p)| (a.min(p), b.max(p)));
    if lo < i64::from(caps.min_position) || hi > i64::from(caps.max_position) {
        return Err(LinkError::Limits(format!(
            "{name} would move to {lo}..{hi} steps, outside its range {}..{}",
            caps.min_position, caps.max_position
        )));
    }
    let min_interval = hz / f64::from(caps.max_step_rate_hz.max(1));
    for s in &plan.segments {
        let last = i64::from(s.interval) + i64::from(s.add) * (i64::from(s.count) - 1);
        if (i64::from(s.interval).min(last) as f64) < min_interval {
            return Err(LinkError::Limits(format!(
                "{name} would step at {:.0} steps/s, above its limit {}",
                hz / (i64::from(s.interval).min(last).max(1) as f64),
                caps.max_step_rate_hz
            )));
        }
    }
    Ok(())
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn shaft_motion_is_continuous_and_its_rate_is_the_angle_derivative() {
        let m = ShaftMotion {
            omega_radps: 1.0,
            ramp_s: 2.0,
            hold_until_s: 10.0,
        };
        for t in [0.5, 1.999, 2.0, 5.0, 9.999, 10.0, 10.5, 11.9] {
            let h = 1e-6;
            let d = (m.angle_rad(t + h) - m.angle_rad(t - h)) / (2.0 * h);
            assert!(
                (d - m.rate_radps(t)).abs() < 1e-5,
                "t = {t}: {d} vs {}",
                m.rate_radps(t)
            );
        }
        // At rest at the end: total angle = omega (hold - ramp / 2) + omega ramp / 2.
        assert!((m.angle_rad(12.0) - 10.0).abs() < 1e-12);
        assert_eq!(m.rate_radps(12.0), 0.0);
    }
}
