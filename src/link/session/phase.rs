//! The experiment's phases and their schedule, in one place, as a pure
//! function of (phase, MCU time, events). The motion phases are a view of the
//! stream core's state ([`super::StreamCore::phase`]): it moves them on by the
//! MCU clocks it is told of (telemetry, timed actions) and a stop, and reports
//! each change as [`super::StreamEvent::Phase`]; the daemon adds the phases
//! before the motion (connect, verify, slider) and logs them all under one
//! name (`phase`).

use serde::Serialize;

use super::StreamReport;
use crate::clock::McuHz;

/// The experiment's states, in order (`Stop` also follows a Ctrl-C).
#[derive(Debug, Clone, Copy, PartialEq, Eq, PartialOrd, Ord, Serialize)]
#[serde(rename_all = "kebab-case")]
pub enum Phase {
    /// 1. Connect and handshake.
    Connect,
    /// 2. Check limits and the profile.
    Verify,
    /// 3. Move the slider to R (when fitted).
    Slider,
    /// 4. Spin the table up and wait for a steady rate.
    SpinUp,
    /// 5. Release the subsatellite clamp.
    Release,
    /// 6. Stream the L1 profile.
    Transit,
    /// 7. Observe with the climber parked.
    Observe,
    /// 8. Reel stopped, shaft ramping down.
    Stop,
    /// The run completed.
    Finished,
    /// The run ended early (Ctrl-C or a fault).
    Aborted,
}

/// Where the motion phases start, on the MCU clock [ticks].
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Schedule {
    /// The table starts to turn.
    pub spin_up: f64,
    /// The clamp releases.
    pub release: f64,
    /// The reel profile starts (profile t = 0).
    pub transit: f64,
    /// The reel profile ends.
    pub observe: f64,
    /// The observation ends and the table ramps down.
    pub stop: f64,
}

impl Schedule {
    /// The schedule of a placed plan whose clamp releases `release_lead_s` before the transit.
    pub fn of(report: &StreamReport, release_lead_s: f64) -> Self {
        let hz = f64::from(report.clock_hz);
        let transit = report.reel.start_clock as f64;
        let reel_end = report.reel.ideal.last().map_or(transit, |s| s.0 as f64);
        Self {
            spin_up: report.shaft.start_clock as f64,
            release: transit - McuHz(hz).ticks_f(release_lead_s),
            transit,
            observe: reel_end.max(transit),
            stop: report.shaft.start_clock as f64 + McuHz(hz).ticks_f(report.motion.hold_until_s),
        }
    }

    /// Where `phase` starts [ticks], for a motion phase.
    pub fn start_of(&self, phase: Phase) -> Option<f64> {
        match phase {
            Phase::SpinUp => Some(self.spin_up),
            Phase::Release => Some(self.release),
            Phase::Transit => Some(self.transit),
            Phase::Observe => Some(self.observe),
            Phase::Stop => Some(self.stop),
            _ => None,
        }
    }
}

/// What moves the phase on.
#[derive(Debug, Clone, Copy, PartialEq)]
pub enum Event {
    /// The MCU clock reached this [ticks] (telemetry, a timed action).
    Clock(f64),
    /// The operator asked for a controlled stop.
    OperatorStop,
    /// The run ended: completed or not.
    Ended {
        /// It completed.
        completed: bool,
    },
}

/// The phase after `event`. Motion phases follow the MCU clock in order and
/// never go back; a stop request goes to `Stop` from any motion phase; the
/// end goes to `Finished` or `Aborted` from anywhere.
pub fn next(phase: Phase, schedule: &Schedule, event: Event) -> Phase {
    match event {
        Event::Ended { completed: true } => Phase::Finished,
        Event::Ended { completed: false } => Phase::Aborted,
        Event::OperatorStop if phase < Phase::Stop => Phase::Stop,
        Event::OperatorStop => phase,
        Event::Clock(_) if phase < Phase::SpinUp || phase >= Phase::Stop => phase,
        Event::Clock(now) => [
            Phase::Stop,
            Phase::Observe,
            Phase::Transit,
            Phase::Release,
            Phase::SpinUp,
        ]
        .into_iter()
        .find(|&p| schedule.start_of(p).is_some_and(|t| now >= t))
        .map_or(phase, |p| p.max(phase)),
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn sched() -> Schedule {
        Schedule {
            spin_up: 1000.0,
            release: 3950.0,
            transit: 4000.0,
            observe: 7600.0,
            stop: 10_600.0,
        }
    }

    #[test]
    fn motion_phases_follow_the_mcu_clock_in_order() {
        let s = sched();
        let mut p = Phase::SpinUp;
        let mut seen = vec![p];
        for t in (1000..12_000).step_by(20) {
            let q = next(p, &s, Event::Clock(f64::from(t)));
            if q != p {
                seen.push(q);
                assert_eq!(s.start_of(q).map(|x| f64::from(t) >= x), Some(true));
            }
            p = q;
        }
        assert_eq!(
            seen,
            [
                Phase::SpinUp,
                Phase::Release,
                Phase::Transit,
                Phase::Observe,
                Phase::Stop
            ]
        );
    }

    #[test]
    fn a_late_sample_skips_ahead_but_never_back() {
        let s = sched();
        // The first sample after a gap is already in the observation.
        assert_eq!(next(Phase::SpinUp, &s, Event::Clock(8000.0)), Phase::Observe);
        // An old sample does not undo a phase.
        assert_eq!(next(Phase::Observe, &s, Event::Clock(2000.0)), Phase::Observe);
        // Before the motion, the clock moves nothing.
        assert_eq!(next(Phase::Verify, &s, Event::Clock(9000.0)), Phase::Verify);
    }

    #[test]
    fn a_stop_request_and_the_end_override_the_schedule() {
        let s = sched();
        assert_eq!(next(Phase::Transit, &s, Event::OperatorStop), Phase::Stop);
        assert_eq!(next(Phase::Stop, &s, Event::Clock(4000.0)), Phase::Stop);
        assert_eq!(next(Phase::Stop, &s, Event::OperatorStop), Phase::Stop);
        assert_eq!(
            next(Phase::Transit, &s, Event::Ended { completed: false }),
            Phase::Aborted
        );
        assert_eq!(next(Phase::Stop, &s, Event::Ended { completed: true }), Phase::Finished);
    }
}
