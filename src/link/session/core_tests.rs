//! The stream core's transitions and abort paths, on manual time: an ideal
//! MCU double answers from the placed plan (telemetry every 20 ms at the
//! ideal positions, the clamp release at its clock), and every tick is a
//! value, so each test is deterministic.

use firmware_protocol::message::{
    Action, Axis, AxisCaps, HostMessage, McuMessage, PerAxis, RefuseReason, ShutdownReason,
};

use super::*;
use crate::link::session::{plan, McuInfo};
use crate::profile::{ConstantSpeed, Profile, SampledProfile};

const HZ: f64 = 1e6;

fn info() -> McuInfo {
    let reel = AxisCaps {
        present: true,
        steps_per_unit: 40_000.0,
        max_step_rate_hz: 20_000,
        queue_capacity: 64,
        min_position: -20_000,
        max_position: 20_000,
    };
    let shaft = AxisCaps {
        steps_per_unit: 32_000.0,
        min_position: i32::MIN,
        max_position: i32::MAX,
        ..reel
    };
    McuInfo {
        clock_hz: 1_000_000,
        receive_window: 8,
        heartbeat_timeout_ms: 250,
        axes: PerAxis([reel, shaft, AxisCaps { present: false, ..reel }]),
        firmware_version: 2,
        shutdown_at_connect: None,
        outputs: 0,
    }
}

fn cfg() -> StreamConfig {
    StreamConfig {
        spin_up_s: 0.3,
        settle_s: 0.3,
        observe_s: 0.1,
        lead_s: 0.2,
        ..StreamConfig::default()
    }
}

fn profile() -> ConstantSpeed {
    ConstantSpeed {
        l1_start_m: 0.04,
        l1_end_m: 0.09,
        duration_s: 1.0,
        ramp_mps2: None,
    }
}

/// The core, an ideal MCU around it, and everything that went out.
struct Bench {
    core: StreamCore,
    t_s: f64,
    sent: Vec<HostMessage>,
    events: Vec<StreamEvent>,
    /// The MCU reports the release this late [ticks]; `None`: never.
    release_late: Option<u64>,
    released: bool,
    next_telemetry_s: f64,
    /// Telemetry of the shaft at this fraction of its planned position.
    shaft_scale: f64,
    telemetry: bool,
}

impl Bench {
    fn new() -> Self {
        Self::with(cfg())
    }

    fn with(cfg: StreamConfig) -> Self {
        let report = plan(&info(), &profile(), &cfg, 0).expect("plan");
        let (core, out) = StreamCore::start(report, &cfg, info().axes, at(0.5, false));
        let mut b = Self {
            core,
            t_s: 0.5,
            sent: Vec::new(),
            events: Vec::new(),
            release_late: Some(0),
            released: false,
            next_telemetry_s: 0.5,
            shaft_scale: 1.0,
            telemetry: true,
        };
        b.take(out);
        b
    }

    fn take(&mut self, out: Outbox) {
        self.sent.extend(out.send);
        self.events.extend(out.events);
    }

    fn clock(&self) -> u64 {
        (self.t_s * HZ).round() as u64
    }

    /// One 2 ms step of manual time: what the MCU reports by then, then a
    /// tick. What the core put out is kept, also when it ends in an error.
    fn step(&mut self, stop: bool) -> Result<bool, LinkError> {
        let mut out = Outbox::default();
        let r = self.step_into(stop, &mut out);
        self.take(out);
        r
    }

    fn step_into(&mut self, stop: bool, out: &mut Outbox) -> Result<bool, LinkError> {
        self.t_s += 0.002;
        let clock = self.clock();
        let release = self.core.release_at;
        if let (false, Some(late)) = (self.released, self.release_late) {
            if clock >= release + late && self.core.clamp() == ClampRelease::Scheduled {
                self.released = true;
                let msg = McuMessage::ActionRan {
                    action: Action::Clamp { hold: false },
                    scheduled: release,
                    clock: release + late,
                };
                self.core.on_message(msg, self.t_s, out)?;
            }
        }
        if self.telemetry && self.t_s >= self.next_telemetry_s {
            self.next_telemetry_s += 0.02;
            let msg = self.telemetry_at(clock);
            self.core.on_message(msg, self.t_s, out)?;
        }
        self.core.on_tick(at(self.t_s, stop), out)
    }

    fn telemetry_at(&self, clock: u64) -> McuMessage {
        let pos = |p: &crate::link::steps::StepPlan| {
            let k = p.ideal.partition_point(|s| s.0 <= clock);
            if k == 0 {
                0
            } else {
                p.ideal[k - 1].1 as i32
            }
        };
        let r = self.core.report();
        let shaft = (f64::from(pos(&r.shaft)) * self.shaft_scale) as i32;
        McuMessage::Telemetry {
            clock,
            position: PerAxis([pos(&r.reel), shaft, 0]),
            queue_depth: PerAxis([0; 3]),
            faults: 0,
            limit_switches: 0,
            clamp_hold: !self.released,
        }
    }

    /// Steps until the core is done, errs, or `until_s` passes.
    fn run(&mut self, until_s: f64, stop_at_s: Option<f64>) -> Result<bool, LinkError> {
        while self.t_s < until_s {
            let stop = stop_at_s.is_some_and(|s| self.t_s >= s);
            if self.step(stop)? {
                return Ok(true);
            }
        }
        Ok(false)
    }

    /// The phases the core reported, in order.
    fn phases(&self) -> Vec<Phase> {
        self.events
            .iter()
            .filter_map(|e| match e {
                StreamEvent::Phase { phase, .. } => Some(*phase),
                _ => None,
            })
            .collect()
    }

    fn reel_steps_sent(&self) -> i64 {
        queued(&self.sent, Axis::Reel)
    }
}

fn queued(sent: &[HostMessage], axis: Axis) -> i64 {
    sent.iter()
        .map(|m| match *m {
            HostMessage::QueueStep {
                axis: a, dir, count, ..
            } if a == axis => {
                let sign = if dir == firmware_protocol::message::Direction::Forward {
                    1
                } else {
                    -1
                };
                sign * i64::from(count)
            }
            _ => 0,
        })
        .sum()
}

fn at(t_s: f64, stop_requested: bool) -> Tick {
    Tick {
        mcu: t_s * HZ,
        host_s: t_s,
        fit: Some(ClockFit {
            offset_ticks: 0.0,
            ticks_per_s: HZ,
        }),
        stop_requested,
    }
}

#[test]
fn start_places_the_plan_after_the_lead_and_sends_the_preliminaries_in_order() {
    let b = Bench::new();
    let start = (0.7 * HZ) as u64;
    assert_eq!(b.core.report().shaft.start_clock, start);
    let first: Vec<_> = b.sent.iter().take(6).copied().collect();
    assert_eq!(
        first,
        vec![
            HostMessage::Schedule {
                clock: 0,
                action: Action::Clamp { hold: true }
            },
            HostMessage::ConfigureTelemetry { period_ticks: 20_000 },
            HostMessage::Schedule {
                clock: start - 20_000,
                action: Action::EnableDrivers { on: true }
            },
            HostMessage::ResetStepClock {
                axis: Axis::MainShaft,
                clock: start
            },
            HostMessage::ResetStepClock {
                axis: Axis::Reel,
                clock: b.core.report().reel.start_clock
            },
            HostMessage::Schedule {
                clock: b.core.report().reel.start_clock - 50_000,
                action: Action::Clamp { hold: false }
            },
        ]
    );
    assert!(matches!(b.events[0], StreamEvent::Planned(_)));
    assert!(matches!(b.events[1], StreamEvent::ClockFit(_)));
    assert_eq!(b.core.state(), StreamState::Running { steady: false });
}

#[test]
fn a_whole_transit_runs_to_done_completed_with_every_step_sent_once() {
    let mut b = Bench::new();
    assert!(b.run(10.0, None).expect("runs"), "done by 10 s");
    assert_eq!(b.core.state(), StreamState::Done(StreamEnd::Completed));
    let steady = b.events.iter().find_map(|e| match e {
        StreamEvent::Steady { measured_radps } => Some(*measured_radps),
        _ => None,
    });
    let omega = cfg().omega_radps;
    assert!(steady.is_some_and(|w| (w / omega - 1.0).abs() < 0.01), "{steady:?}");
    let reel_end = b.core.report().reel.ideal.last().expect("steps").1;
    assert_eq!(b.reel_steps_sent(), reel_end, "the reel's steps add up to the plan");
    let shaft_end = b.core.report().shaft.ideal.last().expect("steps").1;
    assert_eq!(queued(&b.sent, Axis::MainShaft), shaft_end);
    assert_eq!(b.core.clamp(), ClampRelease::Ran(b.core.release_at));
    let (_, end, stats) = b.core.into_outcome();
    assert_eq!(end, StreamEnd::Completed);
    assert!(
        stats.min_lead_s > 0.0,
        "every segment went out before its first step: {}",
        stats.min_lead_s
    );
}

#[test]
fn the_phase_is_a_view_of_the_state_and_the_clock_reported_in_order_at_each_scheduled_start() {
    let mut b = Bench::new();
    assert_eq!(b.core.phase(), Phase::SpinUp, "a placed plan starts in the spin-up");
    let sched = Schedule::of(b.core.report(), cfg().release_lead_s);
    let mut seen = vec![Phase::SpinUp];
    while !b.step(false).expect("runs") {
        let now = b.clock() as f64;
        let p = b.core.phase();
        // The view follows the MCU clock (20 ms telemetry: at most that late).
        // (The spin-up is the placed plan's phase, its start still ahead.)
        if let Some(start) = sched.start_of(p).filter(|_| p != Phase::SpinUp) {
            assert!(now >= start, "{p:?} before its start");
        }
        if seen.last() != Some(&p) {
            seen.push(p);
        }
    }
    assert_eq!(b.core.phase(), Phase::Finished);
    seen.push(Phase::Finished);
    let all = [
        Phase::SpinUp,
        Phase::Release,
        Phase::Transit,
        Phase::Observe,
        Phase::Stop,
        Phase::Finished,
    ];
    assert_eq!(seen, all, "the view");
    assert_eq!(b.phases(), all, "the events");
    for e in &b.events {
        if let StreamEvent::Phase {
            phase,
            start_clock: Some(c),
        } = e
        {
            assert_eq!(sched.start_of(*phase), Some(*c), "{phase:?} at its scheduled start");
        }
    }
}

#[test]
fn a_stop_is_phase_stop_and_ends_aborted_and_a_failed_check_ends_aborted() {
    let mut b = Bench::new();
    let transit_s = b.core.report().reel.start_clock as f64 / HZ;
    assert!(b.run(10.0, Some(transit_s + 0.3)).expect("runs"));
    assert_eq!(
        b.phases(),
        [
            Phase::SpinUp,
            Phase::Release,
            Phase::Transit,
            Phase::Stop,
            Phase::Aborted
        ]
    );
    let mut b = Bench::new();
    b.shaft_scale = 0.9;
    b.run(10.0, None).expect_err("aborts");
    assert_eq!(b.core.phase(), Phase::Aborted);
    assert_eq!(b.phases().last(), Some(&Phase::Aborted));
}

#[test]
fn segments_go_out_no_earlier_than_the_lookahead() {
    let mut b = Bench::with(StreamConfig {
        lookahead_s: 0.5,
        ..cfg()
    });
    let first_reel = b.core.report().reel.start_clock as f64 / HZ;
    b.run(first_reel - 0.51, None).expect("runs");
    assert_eq!(b.reel_steps_sent(), 0, "no reel segment before its lookahead");
    assert!(
        queued(&b.sent, Axis::MainShaft) > 0,
        "the shaft's first segments are out"
    );
    b.run(first_reel - 0.49, None).expect("runs");
    assert!(b.reel_steps_sent() > 0, "the reel's first segment is out 0.5 s ahead");
}

#[test]
fn a_stop_before_the_release_cancels_it_halts_the_reel_and_ramps_the_shaft_down() {
    let mut b = Bench::new();
    assert!(b.run(10.0, Some(0.9)).expect("runs"));
    assert_eq!(b.core.state(), StreamState::Done(StreamEnd::Stopped));
    assert_eq!(b.core.clamp(), ClampRelease::Cancelled);
    let cancel = b.sent.iter().position(|m| {
        *m == HostMessage::CancelAction {
            action: Action::Clamp { hold: false },
        }
    });
    let halt = b.sent.iter().position(|m| *m == HostMessage::Halt { axis: Axis::Reel });
    assert!(
        cancel.is_some() && halt.is_some() && cancel < halt,
        "{cancel:?} {halt:?}"
    );
    assert!(b.events.iter().any(|e| matches!(e, StreamEvent::Stopping { .. })));
    // The shaft turned less than its plan: it ramped down early.
    let planned = b.core.report().shaft.ideal.last().expect("steps").1;
    let shaft = queued(&b.sent, Axis::MainShaft);
    assert!(shaft > 0 && shaft < planned, "{shaft} of {planned}");
    assert_eq!(b.core.into_outcome().1, StreamEnd::Stopped);
}

#[test]
fn a_stop_after_the_release_leaves_it_alone() {
    let mut b = Bench::with(StreamConfig {
        lookahead_s: 0.3,
        ..cfg()
    });
    let transit_s = b.core.report().reel.start_clock as f64 / HZ;
    assert!(b.run(10.0, Some(transit_s + 0.3)).expect("runs"));
    assert!(matches!(b.core.clamp(), ClampRelease::Ran(_)));
    assert!(!b.sent.iter().any(|m| matches!(m, HostMessage::CancelAction { .. })));
    assert!(b.sent.contains(&HostMessage::Halt { axis: Axis::Reel }));
    assert_eq!(b.core.state(), StreamState::Done(StreamEnd::Stopped));
}

#[test]
fn a_table_at_the_wrong_rate_aborts_before_the_release_and_cancels_it() {
    let mut b = Bench::new();
    b.shaft_scale = 0.9;
    let e = b.run(10.0, None).expect_err("aborts");
    assert!(
        matches!(e, LinkError::Fault(ref s) if s.contains("not at a steady")),
        "{e}"
    );
    assert_eq!(b.core.state(), StreamState::Aborted);
    assert!(b.sent.contains(&HostMessage::CancelAction {
        action: Action::Clamp { hold: false }
    }));
}

#[test]
fn no_shaft_telemetry_by_the_transit_aborts() {
    let mut b = Bench::new();
    b.telemetry = false;
    let e = b.run(10.0, None).expect_err("aborts");
    assert!(
        matches!(e, LinkError::Fault(ref s) if s.contains("never checked")),
        "{e}"
    );
}

#[test]
fn an_unreported_release_aborts_at_its_report_bound_after_its_schedule() {
    let mut b = Bench::new();
    b.release_late = None;
    let e = b.run(10.0, None).expect_err("aborts");
    assert!(
        matches!(e, LinkError::Fault(ref s) if s.contains("did not report the clamp release")),
        "{e}"
    );
    let due_s = b.core.release_at as f64 / HZ + RELEASE_REPORT_S;
    assert!((b.t_s - due_s).abs() < 0.005, "at {} s, due {due_s} s", b.t_s);
}

#[test]
fn a_release_off_its_schedule_by_more_than_the_tolerance_aborts() {
    let mut b = Bench::new();
    b.release_late = Some(1_500);
    let e = b.run(10.0, None).expect_err("aborts");
    assert!(
        matches!(e, LinkError::Fault(ref s) if s.contains("1.500 ms from its schedule")),
        "{e}"
    );
    // The late release itself is reported before the abort: the run's log has it.
    let release_at = b.core.release_at;
    assert!(b.events.iter().any(|e| matches!(e,
        StreamEvent::ActionRan { scheduled, clock, .. } if *scheduled == release_at && *clock == release_at + 1_500)));
}

#[test]
fn a_shutdown_or_a_refusal_from_the_mcu_ends_the_stream_with_it() {
    let mut b = Bench::new();
    let mut out = Outbox::default();
    let shut = McuMessage::Shutdown {
        reason: ShutdownReason::LinkDead,
        clock: 5,
    };
    let e = b.core.on_message(shut, 0.6, &mut out).expect_err("shutdown");
    assert!(matches!(
        e,
        LinkError::Shutdown {
            reason: ShutdownReason::LinkDead,
            clock: 5
        }
    ));
    assert_eq!(b.core.state(), StreamState::Aborted);
    let mut b = Bench::new();
    let no = McuMessage::Refused {
        seq: 3,
        command: 4,
        reason: RefuseReason::AxisBusy,
    };
    let e = b.core.on_message(no, 0.6, &mut out).expect_err("refused");
    assert!(matches!(e, LinkError::Refused { seq: 3, .. }), "{e}");
}

/// A re-plan of the rest from `cut_s`: the same constant speed, and its answer.
fn replacement(cut_s: f64) -> (Replacement, std::sync::mpsc::Receiver<bool>) {
    let p = profile();
    let (tx, rx) = std::sync::mpsc::channel();
    let l_cut = p.at(cut_s).l1_m;
    let rest = SampledProfile::from_knots(vec![0.0, 1.0 - cut_s], vec![l_cut, p.l1_end_m], None, None);
    (
        Replacement {
            cut_s,
            profile: rest,
            reply: tx,
        },
        rx,
    )
}

/// The bench run to `t_s` into the transit.
fn into_transit(t_s: f64) -> Bench {
    let mut b = Bench::new();
    let transit_s = b.core.report().reel.start_clock as f64 / HZ;
    assert!(!b.run(transit_s + t_s, None).expect("runs"));
    b
}

#[test]
fn a_replan_before_the_reels_origin_is_known_is_refused_at_once() {
    let mut b = Bench::new();
    let (r, rx) = replacement(0.5);
    let mut out = Outbox::default();
    b.core.on_replacement(r, at(b.t_s, false), &mut out);
    assert!(out.send.is_empty());
    assert_eq!(rx.try_recv(), Ok(false));
}

#[test]
fn a_replan_in_flight_holds_the_reel_until_replaced_then_streams_the_rest() {
    let mut b = into_transit(0.2);
    let (r, rx) = replacement(0.5);
    let mut out = Outbox::default();
    b.core.on_replacement(r, at(b.t_s, false), &mut out);
    let cut = b.core.report().reel.start_clock + 500_000;
    assert_eq!(
        out.send,
        vec![HostMessage::ReplaceAfter {
            axis: Axis::Reel,
            clock: cut
        }]
    );
    b.take(out);
    let before = b.reel_steps_sent();
    b.run(b.t_s + 0.1, None).expect("runs");
    assert_eq!(b.reel_steps_sent(), before, "the reel waits for the MCU's answer");
    // The MCU kept the steps up to the cut (the ideal plan's position there).
    let r = b.core.report();
    let k = r.reel.ideal.partition_point(|s| s.0 <= cut);
    let (last, pos) = r.reel.ideal[k - 1];
    let mut out = Outbox::default();
    let msg = McuMessage::Replaced {
        axis: Axis::Reel,
        last_step_clock: last,
        position: pos as i32,
    };
    b.core.on_message(msg, b.t_s, &mut out).expect("replaced");
    b.take(out);
    assert_eq!(rx.try_recv(), Ok(true));
    assert!(b
        .events
        .iter()
        .any(|e| matches!(e, StreamEvent::Replaced { cut_clock, .. } if *cut_clock == cut)));
    assert!(b.run(10.0, None).expect("runs"));
    assert_eq!(b.core.state(), StreamState::Done(StreamEnd::Completed));
}

#[test]
fn a_replan_refused_too_late_leaves_the_plan_running() {
    let mut b = into_transit(0.2);
    let (r, rx) = replacement(0.5);
    let mut out = Outbox::default();
    b.core.on_replacement(r, at(b.t_s, false), &mut out);
    let no = McuMessage::Refused {
        seq: 9,
        command: 12,
        reason: RefuseReason::TooLate,
    };
    b.core.on_message(no, b.t_s, &mut out).expect("not an error");
    b.take(out);
    assert_eq!(rx.try_recv(), Ok(false));
    assert!(b.events.iter().any(|e| matches!(e, StreamEvent::ReplaceRefused { .. })));
    assert!(b.run(10.0, None).expect("runs"));
    assert_eq!(b.reel_steps_sent(), b.core.report().reel.ideal.last().expect("steps").1);
}

#[test]
fn a_replan_whose_cut_is_too_close_is_not_sent() {
    let mut b = into_transit(0.2);
    let (r, rx) = replacement(0.25);
    let mut out = Outbox::default();
    b.core.on_replacement(r, at(b.t_s, false), &mut out);
    assert!(out.send.is_empty(), "a cut 50 ms ahead is under {MIN_CUT_AHEAD_S} s");
    assert_eq!(rx.try_recv(), Ok(false));
}

#[test]
fn an_unanswered_replace_after_is_a_dead_link_after_one_second() {
    let mut b = into_transit(0.2);
    let (r, _rx) = replacement(0.9);
    let mut out = Outbox::default();
    let sent_s = b.t_s;
    b.core.on_replacement(r, at(b.t_s, false), &mut out);
    let e = b.run(10.0, None).expect_err("times out");
    assert!(matches!(e, LinkError::Timeout(_)), "{e}");
    assert!(
        (b.t_s - sent_s - REPLACE_ANSWER_S).abs() < 0.005,
        "after {} s",
        b.t_s - sent_s
    );
}

#[test]
fn a_replaced_after_a_stop_keeps_the_reel_halted_and_an_unasked_one_is_an_error() {
    let mut b = into_transit(0.2);
    let (r, rx) = replacement(0.6);
    let mut out = Outbox::default();
    b.core.on_replacement(r, at(b.t_s, false), &mut out);
    b.step(true).expect("stops");
    assert_eq!(b.core.state(), StreamState::Stopping);
    let msg = McuMessage::Replaced {
        axis: Axis::Reel,
        last_step_clock: b.clock(),
        position: 0,
    };
    b.core.on_message(msg, b.t_s, &mut out).expect("answered");
    assert_eq!(rx.try_recv(), Ok(false));
    let e = b.core.on_message(msg, b.t_s, &mut out).expect_err("not asked for");
    assert!(matches!(e, LinkError::Protocol(_)), "{e}");
}
